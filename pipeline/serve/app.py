"""The forecast service's ASGI application (docs/serve.md): ``GET /health``, ``GET /routes``, ``POST /forecast``
and the web map at ``/``.

``POST /forecast`` is ``pipeline.predict.api.forecast_flight`` on the models of the current
:class:`pipeline.serve.store.ModelSet` and ``pipeline.predict.export.to_geojson`` of its result: what
``python -m pipeline.predict`` writes for the same request and seed. A request takes the current set once and
finishes on it while a reload swaps in another. Route names are only looked up among the lake's routes, never
used to build a path.
"""

from __future__ import annotations

import threading
from contextlib import asynccontextmanager
from pathlib import Path

import orjson
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from fastapi.staticfiles import StaticFiles

from pipeline.lake import LakeError
from pipeline.predict.api import METAR_FLAGS, PredictionError, check_start, forecast_flight
from pipeline.predict.export import to_geojson
from pipeline.predict.weather import WeatherInputError
from pipeline.serve.limits import MAX_BODY_BYTES, BodyLimit
from pipeline.serve.schema import ForecastRequest
from pipeline.serve.store import DEFAULT_POLL_S, ModelStore

WEB_DIR = Path(__file__).resolve().parent / "web"
HTTP_METAR_FIELDS = "the request's 'metar' or 'features' field"


def _json(doc, status: int = 200) -> Response:
    """``doc`` as compact JSON, every non-finite float written as null (JSON has no NaN): orjson, whose floats
    are the shortest text that reads back to the same double, as ``json.dumps`` writes them, at ~10× its
    speed on a forecast's ~2 MB of run coordinates."""
    return Response(orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY), status_code=status,
                    media_type="application/json")


def _field_error(field: str, label: str, msg: str, status: int = 422) -> Response:
    return _json({"detail": [{"loc": ["body", field], "msg": f"{label}: {msg}"}]}, status)


def _validation_detail(exc: RequestValidationError) -> list[dict]:
    out = []
    for e in exc.errors():
        loc = [str(x) for x in e.get("loc", ())]
        field = ".".join(loc[1:]) if len(loc) > 1 and loc[0] == "body" else ".".join(loc) or "body"
        msg = str(e.get("msg", "invalid"))
        if e.get("type") == "json_invalid":
            field, msg = "body", f"malformed JSON ({e.get('ctx', {}).get('error', msg)})"
        elif e.get("type") == "missing":
            msg = "field required"
        out.append({"loc": loc, "msg": f"{field}: {msg}", "type": e.get("type")})
    return out


def _prediction_error(exc: Exception) -> Response:
    """A request the models cannot serve: 422 with the message, naming the request's fields."""
    msg = str(exc).replace(METAR_FLAGS, HTTP_METAR_FIELDS)
    if isinstance(exc, WeatherInputError):
        return _json({"detail": [{"loc": ["body", "metar"], "msg": f"metar/features: {msg}"}]}, 422)
    return _json({"detail": msg}, 422)


def create_app(data_root, *, device: str = "cpu", poll_s: float = DEFAULT_POLL_S, watch: bool = True,
               store: ModelStore | None = None, web_dir: Path | None = WEB_DIR,
               max_body_bytes: int = MAX_BODY_BYTES):
    """The service of the lake at ``data_root``: its models loaded now (``pipeline.serve.store``), reloaded as
    the warehouse changes while the app runs (``watch``; checked every ``poll_s``). ``web_dir`` (None: none) is
    served at ``/``."""
    store = store if store is not None else ModelStore(data_root, device=device, poll_s=poll_s)

    @asynccontextmanager
    async def lifespan(_app):
        if watch:
            store.start()
        try:
            yield
        finally:
            store.stop()

    app = FastAPI(title="Trajectory forecast service", lifespan=lifespan,
                  description="Forecasts of one flight from the models the pipeline trained (docs/serve.md).")
    app.state.store = store
    # One forecast at a time per process: the rollout is Python-bound, and threads that interleave their steps
    # under the GIL each finish later than in a queue (4 clients at once: p50 25 s interleaved, 6.7 s queued).
    # Concurrency comes from worker processes (``python -m pipeline.serve --workers N``).
    forecasting = threading.Lock()

    @app.exception_handler(RequestValidationError)
    async def _invalid(_request: Request, exc: RequestValidationError):
        return _json({"detail": _validation_detail(exc)}, 422)

    @app.get("/health")
    def health() -> dict:
        return store.health()

    @app.get("/routes")
    def routes() -> Response:
        return _json(list(store.current().catalog))

    @app.post("/forecast", responses={200: {"description": "GeoJSON FeatureCollection"}})
    def forecast(body: ForecastRequest) -> Response:
        current = store.current()  # this request's models, whatever a reload does meanwhile
        models = current.models.get(body.route)
        if models is None:
            return _json({"detail": f"unknown route {body.route!r}; known routes: {current.route_names}"}, 404)
        mismatch = body.cross_field_error()
        if mismatch is not None:
            return _field_error(mismatch[0], mismatch[0], mismatch[1])
        start = body.start()
        try:
            check_start(models.route, start)
        except PredictionError as exc:  # outside the route's box, or no origin to take off from
            return _field_error("lon_deg", "lon_deg/lat_deg", str(exc))
        try:
            with forecasting:
                fc = forecast_flight(models, start, body.weather(), n_runs=body.runs, seed=body.seed,
                                     setting=body.setting, estimator=body.estimator)
        except (PredictionError, WeatherInputError) as exc:
            return _prediction_error(exc)
        except LakeError as exc:
            return _json({"detail": f"the route's models cannot be read: {exc}"}, 503)
        return _json(to_geojson(fc, arrays=True))

    if web_dir is not None and Path(web_dir).is_dir():
        app.mount("/", StaticFiles(directory=web_dir, html=True, check_dir=False), name="web")
    app.add_middleware(BodyLimit, limit=max_body_bytes)
    return app
