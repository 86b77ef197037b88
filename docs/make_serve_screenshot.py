"""Screenshot of the forecast service's web map with headless Chromium (Debian's `chromium`, driven by playwright).

    python docs/make_serve_screenshot.py --data-root data --out docs/img/serve_map.png

Starts `python -m pipeline.serve` on a free localhost port against a trained lake, opens the page, submits the
first route's example (or --route's) and saves the page once the forecast is drawn.
"""

import argparse
import json
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--hide-scrollbars"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_healthy(base: str, proc: subprocess.Popen, log: Path, timeout_s: float = 180) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"pipeline.serve exited with {proc.returncode}:\n{log.read_text()[-3000:]}")
        try:
            with urllib.request.urlopen(base + "/health", timeout=5) as r:
                if r.status == 200 and json.loads(r.read())["status"] == "ok":
                    return
        except OSError:
            pass
        time.sleep(0.5)
    raise TimeoutError(f"pipeline.serve did not answer /health in {timeout_s:.0f} s")


def capture(base: str, out: Path, route: str | None, width_px: int, height_px: int) -> None:
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium")
    if chromium is None:
        raise SystemExit("chromium not found on PATH: run `make install` (or apt-get install chromium)")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_FLAGS)
        try:
            page = browser.new_page(viewport={"width": width_px, "height": height_px})
            page.goto(base + "/")
            page.wait_for_function("document.body.dataset.state === 'ready'", timeout=30_000)
            if route:
                page.select_option("#route", route)
            page.click("#submit")
            page.wait_for_function("['drawn', 'error'].includes(document.body.dataset.state)", timeout=180_000)
            if page.evaluate("document.body.dataset.state") != "drawn":
                raise RuntimeError(f"the page shows an error: {page.inner_text('#error')}")
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out))
        finally:
            browser.close()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data-root", default="data", help="a trained data lake (make demo)")
    p.add_argument("--out", default=str(ROOT / "docs" / "img" / "serve_map.png"))
    p.add_argument("--route", default=None, help="route to show (default: the first the service lists)")
    p.add_argument("--size", default="1280,800", help="viewport WIDTH,HEIGHT in pixels")
    a = p.parse_args(argv)
    w, h = (int(v) for v in a.size.split(","))
    port = free_port()
    log = Path(tempfile.mkdtemp(prefix="serve-shot-")) / "serve.log"
    with open(log, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "pipeline.serve", "--data-root", a.data_root,
                                 "--host", "127.0.0.1", "--port", str(port)], cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(base, proc, log)
        capture(base, Path(a.out), a.route, w, h)
    finally:
        proc.terminate()
        proc.wait(timeout=15)
    print(f"wrote {a.out} ({Path(a.out).stat().st_size // 1024} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
