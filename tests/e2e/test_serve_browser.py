"""The forecast service's web map in a real browser: ``python -m pipeline.serve`` on the trained lake, the page
opened in headless Chromium (Debian's, driven by playwright), the route's example submitted; what the map draws is
the service's GeoJSON for the same request, and a start outside the route's region shows the service's message."""

import json
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
VENDOR = ROOT / "pipeline" / "serve" / "web" / "vendor"
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync"]
STATE_DONE = "['drawn', 'error'].includes(document.body.dataset.state)"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _http(url: str, body: dict | None = None, timeout_s: float = 120) -> tuple[int, object]:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout_s) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


@pytest.fixture(scope="module")
def service(trained_lake, tmp_path_factory):
    """Base URL of the real service on a free localhost port, started as the README starts it."""
    port = _free_port()
    log_path = tmp_path_factory.mktemp("serve") / "serve.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "pipeline.serve", "--data-root", str(trained_lake.data_root),
                                 "--host", "127.0.0.1", "--port", str(port)],
                                cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 180
        while True:
            if proc.poll() is not None:
                pytest.fail(f"pipeline.serve exited with {proc.returncode}:\n{log_path.read_text()[-4000:]}")
            try:
                if _http(base + "/health", timeout_s=5)[0] == 200:
                    break
            except OSError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"pipeline.serve did not answer /health in 180 s:\n{log_path.read_text()[-4000:]}")
            time.sleep(0.5)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module")
def browser():
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.fail("chromium not found on PATH: run `make install` (as root it installs Debian's chromium; "
                    "otherwise `apt-get install chromium`)")
    if not (VENDOR / "leaflet.js").is_file():
        pytest.fail(f"the web map's Leaflet is not vendored ({VENDOR / 'leaflet.js'} missing): run `make install`")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.fail("the Python browser driver playwright is missing: run `make install` (the dev extra)")
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_FLAGS)
        try:
            yield b
        finally:
            b.close()


def _open(browser, base: str):
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(base + "/")
    page.wait_for_function("document.body.dataset.state === 'ready'", timeout=30_000)
    return page, errors


def _by_kind(features: list[dict]) -> dict[str, dict]:
    out = {f["properties"]["kind"]: f for f in features}
    assert len(out) == len(features), f"two features of one kind: {[f['properties']['kind'] for f in features]}"
    return out


def test_the_map_draws_the_services_forecast_for_the_routes_example(browser, service, tmp_path):
    status, routes = _http(service + "/routes")
    assert status == 200 and routes, routes
    route = next((r for r in routes if r["name"] == "LEBL-LEMD"), routes[0])
    page, errors = _open(browser, service)
    page.select_option("#route", route["name"])
    page.click("#submit")
    page.wait_for_function(STATE_DONE, timeout=120_000)
    state = page.evaluate("document.body.dataset.state")
    assert state == "drawn", f"page state {state}: {page.inner_text('#error')}"

    sent = page.evaluate("window.lastRequest")
    assert sent == {k: v for k, v in route["example"].items() if v is not None}  # the form is the example
    options = page.evaluate("(id) => [...document.getElementById(id).options].map((o) => o.value)", "estimator")
    assert options == ["", *route["estimators"]]  # the choices are the service's
    options = page.evaluate("(id) => [...document.getElementById(id).options].map((o) => o.value)", "setting")
    assert options == route["settings"]
    status, api = _http(service + "/forecast", sent)
    assert status == 200, api
    assert page.evaluate("window.lastForecast") == api  # the same request answers the same forecast

    drawn, want = _by_kind(page.evaluate("window.drawnFeatures()")), _by_kind(api["features"])
    assert set(drawn) == set(want) >= {"lateral_corridor_p10_p90", "track", "runs", "start", "predicted_arrival"}
    for kind in want:
        assert drawn[kind]["geometry"] == want[kind]["geometry"], f"the drawn {kind} is not the service's"
    n_runs = want["track"]["properties"]["n_runs"]
    assert n_runs in (sent["runs"], 2 * sent["runs"])  # the setting's runs, or both pipelines' pooled
    assert len(drawn["runs"]["geometry"]["coordinates"]) == n_runs

    times = want["track"]["properties"]["times"]
    band = page.get_attribute("#alt-chart path.band", "d")
    track = page.get_attribute("#alt-chart path.track", "d")
    assert band and band.count("L") + 1 == 2 * len(times)  # the 90 % line out, the 10 % line back
    assert track and track.count("L") + 1 == len(times)

    eta = page.inner_text("#eta")
    arrival = want["predicted_arrival"]["properties"]
    assert arrival["eta_p10"] in eta and arrival["eta_p90"] in eta and arrival["eta"] in eta, eta
    assert errors == []
    shot = tmp_path / "serve_map.png"
    page.screenshot(path=str(shot))
    assert shot.stat().st_size > 10_000
    page.close()


def test_a_start_outside_the_routes_region_shows_the_services_message(browser, service):
    status, routes = _http(service + "/routes")
    route = next((r for r in routes if r["name"] == "LEBL-LEMD"), routes[0])
    page, errors = _open(browser, service)
    page.select_option("#route", route["name"])
    page.fill("#lon_deg", str(route["bbox"]["lon_max"] + 5.0))
    if not page.input_value("#lat_deg"):  # a pre-tactical example: give the whole state
        page.fill("#lat_deg", str(route["bbox"]["lat_min"]))
        page.fill("#alt_m", "9000")
    page.click("#submit")
    page.wait_for_function(STATE_DONE, timeout=60_000)
    assert page.evaluate("document.body.dataset.state") == "error"

    status, api = _http(service + "/forecast", page.evaluate("window.lastRequest"))
    assert status == 422, api
    shown = page.inner_text("#error")
    messages = [d["msg"] for d in api["detail"]] if isinstance(api["detail"], list) else [api["detail"]]
    assert messages and all(m in shown for m in messages), (shown, api)
    assert "lon_deg" in shown
    assert page.evaluate("window.drawnFeatures()") == []
    assert errors == []
    page.close()
