"""Ingest stage (paper §5.1): radar/METAR/GRIB readers, flight splitting, cleaning, Δt resampling and
weather enrichment. Pure functions on data; the Dagster assets in ``assets/ingest.py`` call them."""
