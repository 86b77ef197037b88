"""Ingest stage (paper §5.1): radar/METAR/GRIB readers, flight splitting, cleaning, Δt resampling and
weather enrichment. Pure functions on data; the Dagster assets in ``assets/ingest.py`` call them.

Flow and tables (docs/architecture.md for the contracts):

* ``radar.read_radar_files`` → ``surveillance_points`` (canonical SI schema, rejections counted by reason;
  ``time_s`` is the position time ``lastposupdate``/``last_position`` when the feed has it).
* ``flights.select_route_flights`` → ``flights/YYYY-MM.parquet`` (one row per segmented flight with its
  status: ``kept`` or the reason it was dropped) and ``flights/YYYY-MM.points.parquet`` (kept flights' points).
* ``clean.clean_flights`` + ``resample.resample_flights`` → ``trajectories``. The altitude kept is the feed's
  barometric (pressure) altitude, ``alt_m``: it maps onto GFS pressure levels through the ISA.
* ``metar_reports.read_month_metar`` → ``metar_observations``.
* ``grib.build_weather_cube`` → ``gfs_fields`` (``WeatherCube``).
* ``enrich.enrich_trajectories`` → ``enriched_trajectories`` and ``enriched_flights``.
* ``quality``: the blocking gates on trajectories and enriched trajectories.
"""
