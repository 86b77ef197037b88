"""``python -m pipeline.fetch {radar,metar,gfs,era5} --month YYYY-MM --data-root DATA_ROOT``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

from pipeline.config import ConfigError, load_routes
from pipeline.fetch.era5 import CDS_URL, CdsRetriever, fetch_era5_month
from pipeline.fetch.gfs import GFS_SOURCES, fetch_gfs_month, gfs_source_for_month
from pipeline.fetch.http import FetchError, HttpClient, RetryPolicy
from pipeline.fetch.metar import IEM_ASOS_URL, fetch_metar_month
from pipeline.fetch.opensky import TRINO_HOST, OpenSkyTrino, fetch_radar_month
from pipeline.fetch.plan import plan_month
from pipeline.lake import DataLake

DESCRIPTION = """\
Fetch one month of one source into DATA_ROOT/landing, for the routes in DATA_ROOT/routes.yaml.

sources and what each needs:
  radar  OpenSky Network history (state_vectors_data4 through Trino), one Parquet file per day in
         landing/radar/YYYY-MM/. Needs an OpenSky account with access to the historical database:
         OPENSKY_USERNAME and OPENSKY_PASSWORD in the environment; pip install 'trajimitation[fetch]'.
  metar  Iowa Environmental Mesonet ASOS download (no account), one CSV per route airport and month in
         landing/metar/.
  gfs    NOAA GFS GRIB2 (no account), only t, r, u, v on the isobaric levels and surface sp, gust, cut out
         of each file by byte ranges through its .idx/.inv inventory; cycles 00/06/12/18, steps 0 and 3 h
         (+6 h for the month's last cycle), in landing/gfs/YYYY-MM/. --gfs-source aws (NOAA's cloud
         bucket, 0.25 deg, 2021 on), ncei (NCEI's 0.5 deg historical archive, older months) or auto.
  era5   ERA5 from the Copernicus Climate Data Store, two GRIB files per day in landing/era5/YYYY-MM/.
         Needs a CDS account, its API key in CDSAPI_KEY (CDSAPI_URL optional) and the ERA5 licences
         accepted on the data store's web site; pip install 'trajimitation[fetch]'.

Downloads are retried with backoff on HTTP 429/5xx, rate-limited, resumed, verified, and moved into
landing/ only when complete; files already in landing/ are left as they are (run again to resume).
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m pipeline.fetch", description=DESCRIPTION,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("source", choices=("radar", "metar", "gfs", "era5"))
    p.add_argument("--month", required=True, help="the month to fetch, YYYY-MM")
    p.add_argument("--data-root", required=True, help="the data lake (its routes.yaml says what to fetch)")
    p.add_argument("--days", type=int, default=None,
                   help="only the month's first N days (a trial fetch, e.g. to check an account)")
    p.add_argument("--min-interval-s", type=float, default=RetryPolicy.min_interval_s,
                   help="rate limit: seconds between two requests to a service (default %(default)s)")
    p.add_argument("--max-attempts", type=int, default=RetryPolicy.max_attempts,
                   help="tries per request before giving up (default %(default)s)")
    p.add_argument("--iem-url", default=IEM_ASOS_URL, help="metar: the ASOS service (default %(default)s)")
    p.add_argument("--gfs-source", choices=["auto", *sorted(GFS_SOURCES)], default="auto",
                   help="gfs: which archive (auto: ncei before 2021-03, aws from then on)")
    p.add_argument("--gfs-url", default=None, help="gfs: replace the archive's base URL (a mirror)")
    p.add_argument("--trino-host", default=TRINO_HOST, help="radar: the Trino server (default %(default)s)")
    p.add_argument("--cds-url", default=None, help=f"era5: the data store's API (default CDSAPI_URL or {CDS_URL})")
    return p


def _need_env(*names: str) -> list[str]:
    missing = [n for n in names if not os.environ.get(n)]
    if missing:
        raise FetchError(f"set {' and '.join(missing)} in the environment (see python -m pipeline.fetch --help)")
    return [os.environ[n] for n in names]


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    lake = DataLake(args.data_root)
    progress = lambda d: print(json.dumps(d), file=sys.stderr)  # noqa: E731
    try:
        lake.ensure_root()
        plan = plan_month(load_routes(lake.routes_path), args.month, first_days=args.days)
        client = HttpClient(RetryPolicy(max_attempts=args.max_attempts, min_interval_s=args.min_interval_s),
                            on_event=progress)
        if args.source == "radar":
            user, password = _need_env("OPENSKY_USERNAME", "OPENSKY_PASSWORD")
            db = OpenSkyTrino(user, password, host=args.trino_host)
            report = fetch_radar_month(lake, plan, db.connect, on_progress=progress)
        elif args.source == "metar":
            report = fetch_metar_month(lake, plan, args.iem_url, client, on_progress=progress)
        elif args.source == "gfs":
            source = gfs_source_for_month(args.month) if args.gfs_source == "auto" else GFS_SOURCES[args.gfs_source]
            if args.gfs_url:
                source = dataclasses.replace(source, base_url=args.gfs_url)
            report = fetch_gfs_month(lake, plan, source, client, on_progress=progress)
        else:
            (key,) = _need_env("CDSAPI_KEY")
            url = args.cds_url or os.environ.get("CDSAPI_URL") or CDS_URL
            report = fetch_era5_month(lake, plan, CdsRetriever(key=key, url=url), on_progress=progress)
    except (FetchError, ConfigError, ValueError) as exc:
        print(f"fetch {args.source} {args.month}: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(report.summary()))
    for line in report.empty:
        print(f"no data: {line}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
