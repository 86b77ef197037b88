"""The served models and their hot reload.

A :class:`ModelSet` is every route's :class:`pipeline.predict.api.RouteModels`, the ``/routes`` catalogue and the
fingerprint of the warehouse files they were read from (``pipeline.serve.fingerprint``). :class:`ModelStore`
holds the current set; a request takes it once (:meth:`ModelStore.current`) and finishes on it whatever
happens meanwhile.

Reload: a watcher thread takes the fingerprint every ``poll_s``. A new fingerprint is loaded once it has stayed the
same over one poll (a writer of several files is given time to finish) and no policy folder is half written.
The new set is loaded off the request path, and the fingerprint taken again afterwards: a different one means a
file changed while it was read, and the set is thrown away (tried again at the next poll). Otherwise it is
swapped in under the lock, with the generation one up. A load that fails keeps the old set and is reported
(``reload_error``) until a later fingerprint loads; the same fingerprint is not tried again. A load in which a
model the current set holds can no longer be read (a policy, classifier, spec ... that the new files break) is
such a failure too; models that were missing already stay reported by the forecasts that need them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime

from pipeline.config import RouteConfig, load_routes
from pipeline.lake import DataLake
from pipeline.predict.api import RouteModels, WeatherCubes, load_route_models
from pipeline.serve import fingerprint as fpr
from pipeline.serve.catalog import describe_route
from pipeline.warehouse import Warehouse

DEFAULT_POLL_S = 0.5


class ReloadError(RuntimeError):
    """A model set that could not be loaded; the message says why."""


@dataclass(frozen=True)
class ModelSet:
    generation: int
    loaded_at: str
    """ISO 8601 UTC time the set was swapped in."""
    fingerprint: fpr.Fingerprint
    routes: tuple[RouteConfig, ...]
    models: Mapping[str, RouteModels]
    catalog: tuple[dict, ...]
    """``GET /routes``, one entry per route (``pipeline.serve.catalog``)."""
    digests: Mapping[str, str]
    """Route → digest of the files its models come from."""

    @property
    def route_names(self) -> list[str]:
        return [r.name for r in self.routes]


def _route_files(route: str) -> Callable[[str], bool]:
    """Whether a fingerprinted path belongs to ``route``'s models: its own model folders and calibration, and the
    tables all routes share."""
    marks = (f"/{route}/", f"/{route}-", f"/{route}.")

    def accept(rel: str) -> bool:
        own = rel.startswith("warehouse/models/") or "/forecast_calibration/" in f"/{rel}"
        return not own or any(m in f"/{rel}" for m in marks)

    return accept


def problems(models: Mapping[str, RouteModels]) -> dict[str, str]:
    """``route/what`` → the error reading it, of every model in ``models`` that could not be read."""
    out = {}
    for name, m in models.items():
        parts = {"classifier": m.classifier, "landings": m.landings, "spec": m.spec, "schedules": m.schedules}
        parts.update({f"{pipeline} {key}": p for (pipeline, key), p in m.policies.items()})
        for what, loaded in parts.items():
            if loaded.error is not None:
                out[f"{name}/{what}"] = f"{type(loaded.error).__name__}: {loaded.error}"
    return out


def load_model_set(data_root, device: str, generation: int, fingerprint: fpr.Fingerprint,
                   preload_weather: bool = True) -> ModelSet:
    """Every route's models of the lake at ``data_root`` (raises on a lake that cannot be read at all)."""
    lake = DataLake(data_root)
    wh = Warehouse(lake)
    routes = tuple(load_routes(lake.routes_path))
    weather = WeatherCubes(wh, device)
    models = {r.name: load_route_models(data_root, r.name, device, routes=list(routes), weather=weather)
              for r in routes}
    if preload_weather and any(p.value is not None and p.value.uses_noaa
                               for m in models.values() for p in m.policies.values()):
        weather.preload()
    catalog = tuple(describe_route(wh, models[r.name]) for r in routes)
    return ModelSet(generation=generation, loaded_at=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
                    fingerprint=fingerprint, routes=routes, models=models, catalog=catalog,
                    digests={r.name: fpr.digest(fingerprint, _route_files(r.name)) for r in routes})


class ModelStore:
    """The current :class:`ModelSet` of a lake and its reload (module doc). The first set is loaded here; a lake
    that cannot be loaded raises :class:`ReloadError`."""

    def __init__(self, data_root, device: str = "cpu", poll_s: float = DEFAULT_POLL_S,
                 preload_weather: bool = True):
        self.data_root, self.device, self.poll_s = data_root, device, float(poll_s)
        self.preload_weather = preload_weather
        self._lake = DataLake(data_root)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seen: fpr.Fingerprint | None = None
        self._failed: fpr.Fingerprint | None = None
        self.reload_error: str | None = None
        self.discarded = 0
        """Sets thrown away because a file changed while they were read."""
        for _ in range(20):
            if self._try_load(initial=True):
                break
            time.sleep(self.poll_s)
        else:
            raise ReloadError(f"{data_root}: the warehouse kept changing while its models were read")

    # ---- reading --------------------------------------------------------------------------------------------
    def current(self) -> ModelSet:
        return self._current

    def health(self) -> dict:
        s = self._current
        return {"status": "ok", "routes": s.route_names, "generation": s.generation, "loaded_at": s.loaded_at,
                "models": dict(s.digests), "reload_error": self.reload_error}

    # ---- reloading ------------------------------------------------------------------------------------------
    def _try_load(self, initial: bool = False) -> bool:
        """Load the set of the fingerprint now; True when it was swapped in."""
        before = fpr.take(self._lake)
        if fpr.half_written_policies(before):  # a save_policy in progress: wait for its policy.json
            return False
        generation = 1 if initial else self._current.generation + 1
        try:
            new = load_model_set(self.data_root, self.device, generation, before, self.preload_weather)
        except Exception as exc:
            if fpr.take(self._lake) != before:
                self.discarded += 1
                return False
            if initial:
                raise ReloadError(f"{self.data_root}: cannot load the models: {type(exc).__name__}: {exc}") from exc
            with self._lock:
                self._failed = before
                self.reload_error = f"{type(exc).__name__}: {exc}"
            return False
        if fpr.take(self._lake) != before:  # a file changed while the set was read: never serve a mix
            self.discarded += 1
            return False
        if not initial:
            had = problems(self._current.models)
            worse = {k: v for k, v in problems(new.models).items() if k not in had}
            if worse:  # a model the current set serves no longer reads: keep serving the current one
                with self._lock:
                    self._failed = before
                    self.reload_error = "; ".join(f"{k}: {v}" for k, v in sorted(worse.items()))
                return False
        with self._lock:
            self._current = new
            self._seen = before
            self._failed = None
            self.reload_error = None
        return True

    def check(self) -> bool:
        """One poll (module doc); True when a new set was swapped in."""
        now = fpr.take(self._lake)
        settled = now == self._seen
        self._seen = now
        if not settled or now == self._current.fingerprint or now == self._failed:
            return False
        if fpr.half_written_policies(now):
            return False
        return self._try_load()

    def _watch(self) -> None:
        while not self._stop.wait(self.poll_s):
            try:
                self.check()
            except Exception as exc:  # the watcher keeps going; /health shows what went wrong
                with self._lock:
                    self.reload_error = f"{type(exc).__name__}: {exc}"

    def start(self) -> None:
        """Start the watcher thread (idempotent)."""
        if self._thread is None or not self._thread.is_alive():
            self._stop.clear()
            self._thread = threading.Thread(target=self._watch, name="model-store-watcher", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
            self._thread = None
