"""Screenshot of the Dagster UI's asset graph with headless Chromium (Debian's `chromium` package).

    python docs/make_screenshot.py --out docs/img/asset_graph.png

Starts `dagster-webserver` on a free localhost port against a scratch DAGSTER_HOME, waits until the code
location is loaded, and lets Chromium render the global asset lineage page.
"""

import argparse
import asyncio
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_loaded(port: int, timeout_s: float = 180) -> None:
    q = json.dumps({"query": "{ workspaceOrError { ... on Workspace { locationEntries { locationOrLoadError "
                             "{ __typename } } } } }"}).encode()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            req = urllib.request.Request(f"http://127.0.0.1:{port}/graphql", data=q,
                                         headers={"Content-Type": "application/json"})
            with urllib.request.urlopen(req, timeout=10) as r:
                entries = json.loads(r.read())["data"]["workspaceOrError"]["locationEntries"]
            if entries and entries[0]["locationOrLoadError"]:
                return
        except OSError:
            pass
        time.sleep(1)
    raise TimeoutError("dagster-webserver did not load the code location")


_STATE_JS = """
(() => {
  const groups = %s;
  localStorage.setItem('communityNux', JSON.stringify('1'));
  localStorage.setItem('large-screen-nav-open', 'false');
  localStorage.setItem('asset-graph-open-graph-nodes-global-__GLOBAL__',
                       JSON.stringify({expanded: groups.map((g) => 'global@global:' + g).join(',')}));
  return true;
})()
"""


async def capture(chromium: str, url: str, out: Path, size: str) -> None:
    import base64

    import websockets

    port = free_port()
    profile = tempfile.mkdtemp(prefix="chromium-")
    w, h = (int(v) for v in size.split(","))
    proc = subprocess.Popen([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                             "--disable-background-networking", "--disable-component-update", "--disable-sync",
                             f"--user-data-dir={profile}", "--hide-scrollbars", f"--window-size={w},{h}",
                             f"--remote-debugging-port={port}", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    groups = ["fetch", "landing", "ingest", "clustering", "training", "evaluation"]
    try:
        for _ in range(100):
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2) as r:
                    pages = [p for p in json.loads(r.read()) if p["type"] == "page"]
                if pages:
                    break
            except OSError:
                pass
            time.sleep(0.2)
        async with websockets.connect(pages[0]["webSocketDebuggerUrl"], max_size=2**27) as ws:
            counter = 0

            async def call(method, **params):
                nonlocal counter
                counter += 1
                await ws.send(json.dumps({"id": counter, "method": method, "params": params}))
                while True:
                    msg = json.loads(await ws.recv())
                    if msg.get("id") == counter:
                        return msg.get("result", {})

            await call("Emulation.setDeviceMetricsOverride", width=w, height=h, deviceScaleFactor=1, mobile=False)
            # Open the page once to reach its origin, store the UI state (pop-up dismissed, every group
            # expanded, navigation hidden), then reload so the graph lays itself out and fits the window.
            await call("Page.navigate", url=url)
            await asyncio.sleep(4)
            await call("Runtime.evaluate", expression=_STATE_JS % json.dumps(groups))
            await call("Page.navigate", url=url)
            await asyncio.sleep(10)
            if os.environ.get("SHOT_DEBUG"):
                print(await call("Runtime.evaluate", expression="JSON.stringify(localStorage)", returnByValue=True))
            shot = await call("Page.captureScreenshot", format="png")
            out.write_bytes(base64.b64decode(shot["data"]))
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(ROOT / "docs/img/asset_graph.png"))
    ap.add_argument("--path", default="/asset-groups", help="UI page to render")
    ap.add_argument("--size", default="2400,1300")
    ap.add_argument("--dagster-home", default=None, help="instance to show (default: a scratch one)")
    args = ap.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("chromium not found: apt-get install chromium")
    if args.dagster_home:
        home = Path(args.dagster_home).resolve()
    else:
        home = Path(tempfile.mkdtemp(prefix="dagster-home-"))
        (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    port = free_port()
    env = {**os.environ, "DAGSTER_HOME": str(home)}
    web = subprocess.Popen([str(Path(sys.executable).with_name("dagster-webserver")), "-w", str(ROOT / "workspace.yaml"),
                            "-h", "127.0.0.1", "-p", str(port)], cwd=ROOT, env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_loaded(port)
        out = Path(args.out).resolve()
        out.parent.mkdir(parents=True, exist_ok=True)
        asyncio.run(capture(chromium, f"http://127.0.0.1:{port}{args.path}", out, args.size))
        print(f"wrote {out}")
    finally:
        web.terminate()
        web.wait(timeout=30)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
