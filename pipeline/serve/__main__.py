"""``python -m pipeline.serve --data-root DATA``: serve forecasts of the lake's trained models over HTTP.

Listens on 127.0.0.1:8000 unless told otherwise (``--host 0.0.0.0`` exposes it to the network: the service
has no authentication). The web map is at ``/``, the API's schema at ``/docs`` (docs/serve.md).
"""

from __future__ import annotations

import argparse
import os
import sys


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m pipeline.serve", description=__doc__.split("\n\n")[0])
    p.add_argument("--data-root", default=os.environ.get("DATA_ROOT", "data"), help="data lake root (DATA_ROOT)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--device", default="cpu", help="torch device the policies run on")
    p.add_argument("--poll-s", type=float, default=None,
                   help="seconds between checks of the warehouse for new models (default 0.5)")
    p.add_argument("--no-reload", action="store_true", help="serve the models loaded at start, never reload")
    p.add_argument("--log-level", default="info")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    import uvicorn

    from pipeline.serve.app import create_app
    from pipeline.serve.store import DEFAULT_POLL_S, ReloadError

    try:
        app = create_app(args.data_root, device=args.device, watch=not args.no_reload,
                         poll_s=DEFAULT_POLL_S if args.poll_s is None else args.poll_s)
    except ReloadError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
