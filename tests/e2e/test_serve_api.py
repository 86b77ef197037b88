"""The forecast service on the trained tiny lake: its endpoints, that POST /forecast is the predict command's
forecast, every kind of bad request, and hot reload of the models while requests run."""

import json
import math
import shutil
import threading
import time

import numpy as np
import pandas as pd
import pytest
import torch
from fastapi.testclient import TestClient

from pipeline.config import load_routes
from pipeline.lake import DataLake
from pipeline.predict.api import StartState, predict_flight
from pipeline.predict.estimators import ESTIMATORS
from pipeline.predict.export import to_geojson
from pipeline.serve import fingerprint as fpr
from pipeline.serve import store as store_module
from pipeline.serve.app import create_app
from pipeline.serve.limits import MAX_BODY_BYTES
from pipeline.serve.store import ModelStore
from pipeline.warehouse import CLUSTER_POLICY, Warehouse, atomic_write

ROUTE = "LEBL-LEMD"


@pytest.fixture(scope="module")
def client(trained_lake):
    with TestClient(create_app(trained_lake.data_root, watch=False)) as c:
        yield c


@pytest.fixture(scope="module")
def example(client):
    routes = client.get("/routes").json()
    return next(r for r in routes if r["name"] == ROUTE)["example"]


@pytest.fixture()
def lake_copy(trained_lake, tmp_path):
    root = tmp_path / "lake"
    shutil.copytree(trained_lake.data_root, root)
    return root


def _replace_policy(root, key: str, shift: float, seed: int) -> None:
    """Save cluster ``key``'s policy again with every weight shifted by ``shift`` and the seed ``seed``."""
    wh = Warehouse(DataLake(root))
    policy = wh.policy(CLUSTER_POLICY, key)
    with torch.no_grad():
        for name, param in policy.named_parameters():
            if "log_std" not in name:
                param.add_(shift)
    wh.save_policy(CLUSTER_POLICY, key, policy, dict(policy.meta, seed=seed))


def _nan_to_none(doc):
    """``doc`` with every non-finite float made None: how JSON, which has no NaN, carries it."""
    if isinstance(doc, float):
        return doc if math.isfinite(doc) else None
    if isinstance(doc, dict):
        return {k: _nan_to_none(v) for k, v in doc.items()}
    if isinstance(doc, list | tuple):
        return [_nan_to_none(v) for v in doc]
    return doc


def _wait_generation(c: TestClient, above: int, timeout_s: float = 120.0) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        h = c.get("/health").json()
        if h["generation"] > above:
            return h
        time.sleep(0.05)
    pytest.fail(f"no reload within {timeout_s} s: {c.get('/health').json()}")


# ---- endpoints ---------------------------------------------------------------------------------------------
def test_health_and_routes_describe_the_lake(client, trained_lake):
    lake = DataLake(trained_lake.data_root)
    routes = load_routes(lake.routes_path)
    h = client.get("/health").json()
    assert h["status"] == "ok" and h["routes"] == [r.name for r in routes] and h["generation"] == 1
    assert h["reload_error"] is None and set(h["models"]) == set(h["routes"])
    assert pd.Timestamp(h["loaded_at"]).tzinfo is not None
    got = {r["name"]: r for r in client.get("/routes").json()}
    entry = got[ROUTE]
    route = next(r for r in routes if r.name == ROUTE)
    assert entry["bbox"] == {"lon_min": route.bbox.lon_min, "lon_max": route.bbox.lon_max,
                             "lat_min": route.bbox.lat_min, "lat_max": route.bbox.lat_max}
    assert (entry["origin"], entry["destination"]) == (route.origin.icao, route.destination.icao)
    assert entry["destination_lon_deg"] == route.destination.lon_deg
    assert entry["settings"] == ["MultPolicies", "OnePolicy"]  # both pipelines trained
    assert entry["estimators"] == list(ESTIMATORS)
    wh = Warehouse(lake)
    clf = wh.classifier(ROUTE)
    assert [c["key"] for c in entry["clusters"]] == list(clf.cluster_keys)
    names = wh.cluster_summary()[ROUTE]["names"]
    for c in entry["clusters"]:
        meta = wh.policy(CLUSTER_POLICY, c["key"]).meta
        assert c["name"] == names[c["key"]] and c["n_flights"] > 0
        assert c["policy"]["seed"] == meta["seed"] and c["policy"]["months"] == meta["months"]
        assert c["policy"]["preset"] == "ci"
    assert entry["one_policy"]["months"] and entry["inputs"].startswith("radar")
    assert entry["example"]["route"] == ROUTE


def test_the_example_forecast_is_predict_flights_geojson(client, example, trained_lake):
    r = client.post("/forecast", json=example)
    assert r.status_code == 200, r.text
    doc = r.json()
    kinds = {f["properties"]["kind"]: f["geometry"]["type"] for f in doc["features"]}
    assert kinds == {"track": "LineString", "lateral_corridor_p10_p90": "Polygon", "start": "Point",
                     "predicted_arrival": "Point", "runs": "MultiLineString"}
    t = pd.Timestamp(example["time"]).value / 1e9
    start = StartState(t, example["lon_deg"], example["lat_deg"], example["alt_m"], example["elapsed_s"])
    fc = predict_flight(trained_lake.data_root, ROUTE, start, example.get("features") or example.get("metar"),
                        n_runs=example["runs"], seed=example["seed"], setting=example["setting"])
    assert doc == _nan_to_none(to_geojson(fc))
    runs = next(f for f in doc["features"] if f["properties"]["kind"] == "runs")
    lines = runs["geometry"]["coordinates"]
    assert len(lines) == fc.runs["run"].nunique() >= example["runs"]
    assert all(line[0][:2] == pytest.approx([example["lon_deg"], example["lat_deg"]]) for line in lines)


def test_static_web_map_and_schema(client):
    index = client.get("/")
    assert index.status_code == 200 and "<html" in index.text.lower()
    assert "/forecast" in client.get("/openapi.json").json()["paths"]
    for path in ("/%2e%2e/%2e%2e/pyproject.toml", "/..%2f..%2fpyproject.toml", "/vendor/../../app.py",
                 "/%2e%2e/app.py"):
        r = client.get(path)
        assert r.status_code == 404 and "dependencies" not in r.text and "create_app" not in r.text, path


# ---- bad requests ------------------------------------------------------------------------------------------
def _msgs(r) -> str:
    d = r.json()["detail"]
    return d if isinstance(d, str) else " | ".join(e["msg"] for e in d)


@pytest.mark.parametrize("change, field", [
    ({"route": None}, "route"),
    ({"time": None}, "time"),
    ({"time": "yesterday-ish"}, "time"),
    ({"runs": "many"}, "runs"),
    ({"runs": 0}, "runs"),
    ({"runs": 201}, "runs"),
    ({"lat_deg": 123.0}, "lat_deg"),
    ({"alt_m": None}, "alt_m"),
    ({"setting": "Both"}, "setting"),
    ({"estimator": "Best"}, "estimator"),
    ({"metar": "LEMD 121100Z 19012KT 9999 Q1015"}, "metar"),
    ({"features": {"wind_dir_deg": 1}}, "features"),
    ({"wind": 3}, "wind"),
])
def test_a_bad_field_is_a_422_naming_it(client, example, change, field):
    body = {**example, **change}
    body = {k: v for k, v in body.items() if not (v is None and k in change and k in ("route", "time"))}
    r = client.post("/forecast", json=body)
    assert r.status_code == 422, r.text
    assert any(e["loc"][-1] == field or e["loc"][1:2] == [field] for e in r.json()["detail"]), r.text
    assert field in _msgs(r)


def test_a_start_outside_the_route_names_lon_lat_and_the_box(client, example):
    r = client.post("/forecast", json={**example, "lon_deg": 10.0})
    assert r.status_code == 422
    msg = _msgs(r)
    assert "lon_deg" in msg and "lat_deg" in msg and "bounding box lon [-3.7038, 2.9504]" in msg


@pytest.mark.parametrize("name", ["XX", "../..", "%2e%2e", "../../warehouse", "LEBL-LEMD/../LEBL-LEMD", ""])
def test_unknown_and_path_like_routes(client, example, name):
    r = client.post("/forecast", json={**example, "route": name})
    if name == "":
        assert r.status_code == 422 and "route" in _msgs(r)
        return
    assert r.status_code == 404 and f"{name!r}" in _msgs(r) and ROUTE in _msgs(r)


def test_weather_errors_name_the_field(client, example):
    body = {k: v for k, v in example.items() if k != "features"}
    r = client.post("/forecast", json={**body, "metar": "garbage"})
    assert r.status_code == 422 and "metar" in _msgs(r) and "cannot parse weather report 'garbage'" in _msgs(r)
    r = client.post("/forecast", json=body)  # the ci classifier takes the METAR: none given
    assert r.status_code == 422 and "'metar' or 'features'" in _msgs(r)
    r = client.post("/forecast", json={**example, "metar": "LEMD 121100Z 19012KT 9999 FEW030 15/05 Q1015"})
    assert r.status_code == 422 and "not both" in _msgs(r)


def test_a_month_without_weather_names_the_months_there_are(client, example):
    r = client.post("/forecast", json={**example, "time": "2017-01-10T10:00:00Z"})
    assert r.status_code == 422 and "weather cubes available for ['2016-04']" in _msgs(r)


def test_malformed_and_oversized_bodies(client, example):
    r = client.post("/forecast", content=b'{"route": "LEBL-LEMD", ', headers={"content-type": "application/json"})
    assert r.status_code == 422 and "malformed JSON" in _msgs(r)
    r = client.post("/forecast", content=b"[1, 2]", headers={"content-type": "application/json"})
    assert r.status_code == 422
    big = json.dumps({**example, "metar": "x" * MAX_BODY_BYTES}).encode()
    r = client.post("/forecast", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "64 KiB" in _msgs(r)

    def chunks():  # streamed without a Content-Length, longer than the limit
        for _ in range(MAX_BODY_BYTES // 1024 + 2):
            yield b" " * 1024

    r = client.post("/forecast", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert client.get("/health").status_code == 200


# ---- hot reload --------------------------------------------------------------------------------------------
def test_a_replaced_policy_is_served_after_a_reload(lake_copy, example):
    key = Warehouse(DataLake(lake_copy)).classifier(ROUTE).cluster_keys[0]
    body = {**example, "runs": 2}
    with TestClient(create_app(lake_copy, poll_s=0.05)) as c:
        before = c.get("/health").json()
        old = c.post("/forecast", json=body).json()
        _replace_policy(lake_copy, key, 0.05, seed=4242)
        after = _wait_generation(c, before["generation"])
        assert after["generation"] == before["generation"] + 1 and after["reload_error"] is None
        assert after["models"][ROUTE] != before["models"][ROUTE] and after["loaded_at"] > before["loaded_at"]
        cluster = next(x for x in c.get("/routes").json()[0]["clusters"] if x["key"] == key)
        assert cluster["policy"]["seed"] == 4242
        new = c.post("/forecast", json=body).json()
    track = [f for f in new["features"] if f["properties"]["kind"] == "track"]
    old_track = [f for f in old["features"] if f["properties"]["kind"] == "track"]
    if track[0]["properties"]["cluster"] == key:  # the new weights fly another track
        assert track[0]["geometry"] != old_track[0]["geometry"]


def test_requests_during_repeated_replacements_all_succeed(lake_copy, example):
    keys = Warehouse(DataLake(lake_copy)).classifier(ROUTE).cluster_keys
    body = {**example, "runs": 2}
    stop = threading.Event()
    saves = []

    def writer():
        i = 0
        while not stop.is_set():
            _replace_policy(lake_copy, keys[i % len(keys)], 0.01 * (-1) ** i, seed=1000 + i)
            saves.append(i)
            i += 1
            time.sleep(0.02)

    with TestClient(create_app(lake_copy, poll_s=0.02)) as c:
        first = c.get("/health").json()["generation"]
        w = threading.Thread(target=writer)
        w.start()
        try:
            statuses = []
            for seed in range(3):
                statuses.append(c.post("/forecast", json={**body, "seed": seed}).status_code)
                statuses.append(c.get("/routes").status_code)
        finally:
            stop.set()
            w.join()
        last = _wait_generation(c, first)
        # the last save is what the service settles on
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60:
            cluster = {x["key"]: x for x in c.get("/routes").json()[0]["clusters"]}
            if cluster[keys[(len(saves) - 1) % len(keys)]]["policy"]["seed"] == 1000 + saves[-1]:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the service did not settle on the last saved policy")
        assert c.get("/health").json()["reload_error"] is None
    assert statuses == [200] * len(statuses) and len(saves) > 3 and last["generation"] > first


def test_a_half_written_policy_is_not_loaded(lake_copy):
    store = ModelStore(lake_copy, poll_s=0.01)
    wh = Warehouse(DataLake(lake_copy))
    key = wh.classifier(ROUTE).cluster_keys[0]
    d = wh.policy_dir(CLUSTER_POLICY, key)
    policy = wh.policy(CLUSTER_POLICY, key)
    state = {k: v + 0.5 for k, v in policy.state_dict().items()}
    atomic_write(d / "policy.pt", lambda p: torch.save(state, p))  # save_policy's first half
    fp = fpr.take(DataLake(lake_copy))
    assert fpr.half_written_policies(fp) == [d.relative_to(lake_copy).as_posix()]
    for _ in range(3):
        assert store.check() is False
    assert store.current().generation == 1
    text = (d / "policy.json").read_text()
    atomic_write(d / "policy.json", lambda p: p.write_text(text))  # the second half
    assert store.check() is False  # first seen: let it settle
    assert store.check() is True and store.current().generation == 2


def test_a_load_that_a_writer_races_is_thrown_away(lake_copy, monkeypatch):
    store = ModelStore(lake_copy, poll_s=0.01)
    key = Warehouse(DataLake(lake_copy)).classifier(ROUTE).cluster_keys[0]
    real = store_module.load_model_set
    raced = []

    def racing(*args, **kwargs):
        out = real(*args, **kwargs)
        if not raced:  # a save lands while the set is being read
            _replace_policy(lake_copy, key, 0.02, seed=77)
            raced.append(True)
        return out

    monkeypatch.setattr(store_module, "load_model_set", racing)
    _replace_policy(lake_copy, key, 0.01, seed=76)
    assert store.check() is False  # settling
    assert store.check() is False and store.discarded == 1 and store.current().generation == 1
    assert store.check() is False  # the racing save's fingerprint, first seen: settling
    assert store.check() is True  # now stable: loaded
    seed = store.current().models[ROUTE].policy("MultPolicies", key).meta["seed"]
    assert seed == 77 and store.current().generation == 2


def test_a_failed_reload_keeps_the_old_models_and_says_why(lake_copy):
    store = ModelStore(lake_copy, poll_s=0.01)
    wh = Warehouse(DataLake(lake_copy))
    key = wh.classifier(ROUTE).cluster_keys[0]
    d = wh.policy_dir(CLUSTER_POLICY, key)
    atomic_write(d / "policy.json", lambda p: p.write_text("{not json"))
    store.check()
    assert store.check() is False
    h = store.health()
    assert h["generation"] == 1 and key in h["reload_error"] and "JSON" in h["reload_error"].replace("json", "JSON")
    policy = store.current().models[ROUTE].policy("MultPolicies", key)
    assert np.isfinite(policy.log_std.detach().numpy()).all()  # the old policy is still served
    assert store.check() is False  # the same broken files are not tried again
    _replace_policy_from(policy, wh, key)
    store.check()
    assert store.check() is True and store.health()["reload_error"] is None and store.current().generation == 2


def _replace_policy_from(policy, wh: Warehouse, key: str) -> None:
    wh.save_policy(CLUSTER_POLICY, key, policy, dict(policy.meta, seed=5))


def test_worker_processes_answer_concurrent_requests_alike(trained_lake, client, example, tmp_path):
    """``python -m pipeline.serve --workers 2``: two processes on one port, each answering what one process
    answers for the same request."""
    import socket
    import subprocess
    import sys
    from concurrent.futures import ThreadPoolExecutor
    from pathlib import Path

    import httpx

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = tmp_path / "serve.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "pipeline.serve", "--data-root", str(trained_lake.data_root),
                                 "--port", str(port), "--workers", "2", "--no-reload"],
                                cwd=Path(__file__).resolve().parents[2], stdout=out, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 180
        while True:
            assert proc.poll() is None, log.read_text()[-4000:]
            try:
                if httpx.get(base + "/health", timeout=5).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, log.read_text()[-4000:]
            time.sleep(0.5)
        bodies = [{**example, "seed": s} for s in (1, 2, 3)]
        with ThreadPoolExecutor(3) as ex:
            answers = list(ex.map(lambda b: httpx.post(base + "/forecast", json=b, timeout=300), bodies))
        for body, r in zip(bodies, answers, strict=True):
            assert r.status_code == 200, r.text
            assert r.json() == client.post("/forecast", json=body).json()
    finally:
        proc.terminate()
        proc.wait(timeout=60)
    with pytest.raises(SystemExit):
        from pipeline.serve.__main__ import parse_args

        parse_args(["--workers", "0"])
