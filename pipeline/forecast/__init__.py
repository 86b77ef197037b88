"""The forecast: policies' runs post-processed into a track, a corridor and an ETA interval.

``spec`` holds every constant of the stack (``ForecastSpec``), ``ground`` the floor no forecast point goes below,
``forecaster`` the one code path the evaluation scores and ``pipeline.predict`` hands out.
"""
