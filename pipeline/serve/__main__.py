"""``python -m pipeline.serve --data-root DATA``: serve forecasts of the lake's trained models over HTTP.

Listens on 127.0.0.1:8000 unless told otherwise (``--host 0.0.0.0`` exposes it to the network: the service
has no authentication). The web map is at ``/``, the API's schema at ``/docs`` (docs/serve.md).

``--workers N`` serves from N processes (uvicorn's worker processes, one socket): each loads the models and
watches the warehouse itself, and forecasts one request at a time, so N requests run at once on N cores.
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
    p.add_argument("--workers", type=int, default=1,
                   help="worker processes, each forecasting one request at a time (default 1; about one per core)")
    p.add_argument("--log-level", default="info")
    args = p.parse_args(argv)
    if args.workers < 1:
        p.error(f"--workers must be at least 1, got {args.workers}")
    return args


_SETTINGS_ENV = "PIPELINE_SERVE_SETTINGS"
"""How the parent hands its arguments to the worker processes (``worker_app``)."""


def worker_app():
    """The app of one worker process of ``--workers N``, from the settings its parent wrote."""
    import json

    from pipeline.serve.app import create_app

    settings = json.loads(os.environ[_SETTINGS_ENV])
    return create_app(settings["data_root"], device=settings["device"], watch=settings["watch"],
                      poll_s=settings["poll_s"])


def main(argv=None) -> int:
    args = parse_args(argv)
    import uvicorn

    from pipeline.serve.app import create_app
    from pipeline.serve.store import DEFAULT_POLL_S, ReloadError

    poll_s = DEFAULT_POLL_S if args.poll_s is None else args.poll_s
    try:
        app = create_app(args.data_root, device=args.device, watch=not args.no_reload, poll_s=poll_s)
    except ReloadError as exc:  # checked here, once, before any worker starts
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.workers == 1:
        uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level)
        return 0
    import json

    del app
    os.environ[_SETTINGS_ENV] = json.dumps({"data_root": str(args.data_root), "device": args.device,
                                            "watch": not args.no_reload, "poll_s": poll_s})
    uvicorn.run("pipeline.serve.__main__:worker_app", factory=True, workers=args.workers, host=args.host,
                port=args.port, log_level=args.log_level)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
