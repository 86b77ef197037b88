"""The UI: dagster-webserver on localhost serves the asset graph and partitions over GraphQL."""

import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
GROUPS = {"fetch", "landing", "ingest", "clustering", "training", "evaluation"}

QUERY = """
{
  assetNodes {
    assetKey { path }
    groupName
    description
    isPartitioned
    partitionDefinition { type name }
    dependencyKeys { path }
  }
}
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def graphql(port: int, query: str, variables: dict | None = None) -> dict:
    body = json.dumps({"query": query, "variables": variables or {}}).encode()
    req = urllib.request.Request(f"http://127.0.0.1:{port}/graphql", data=body,
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as resp:
        out = json.loads(resp.read())
    assert "errors" not in out, out.get("errors")
    return out["data"]


@pytest.fixture(scope="module")
def webserver(tmp_path_factory):
    home = tmp_path_factory.mktemp("dagster_home")
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    port = free_port()
    env = {**os.environ, "DAGSTER_HOME": str(home)}
    exe = Path(sys.executable).with_name("dagster-webserver")
    proc = subprocess.Popen([str(exe), "-w", str(ROOT / "workspace.yaml"), "-h", "127.0.0.1", "-p", str(port)],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise RuntimeError(f"dagster-webserver exited: {proc.stderr.read().decode()[-3000:]}")
            try:
                data = graphql(port, "{ workspaceOrError { ... on Workspace { locationEntries { name "
                                     "locationOrLoadError { __typename } } } } }")
                entries = data["workspaceOrError"]["locationEntries"]
                if entries and entries[0]["locationOrLoadError"]:
                    break
            except OSError:
                pass
            time.sleep(1)
        else:
            raise TimeoutError("dagster-webserver did not load the code location within 120 s")
        assert entries[0]["locationOrLoadError"]["__typename"] == "RepositoryLocation", entries
        yield port
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_asset_graph_groups_descriptions_partitions(webserver):
    nodes = graphql(webserver, QUERY)["assetNodes"]
    by_key = {"/".join(n["assetKey"]["path"]): n for n in nodes}
    assert "landing_inventory" in by_key
    for key, node in by_key.items():
        assert node["groupName"] in GROUPS, key
        assert node["description"], key
    landing = by_key["landing_inventory"]
    assert landing["isPartitioned"] and landing["partitionDefinition"]["type"] == "TIME_WINDOW"
    dynamic = [n for n in nodes if n["partitionDefinition"] and n["partitionDefinition"]["type"] == "DYNAMIC"]
    for n in dynamic:
        assert n["partitionDefinition"]["name"] == "clusters"
    # every dependency edge points at an asset of the graph
    for key, node in by_key.items():
        for dep in node["dependencyKeys"]:
            assert "/".join(dep["path"]) in by_key, (key, dep)


def test_monthly_partition_keys_start_at_first_landing_month(webserver):
    q = """query($k: AssetKeyInput!) { assetNodeOrError(assetKey: $k) { ... on AssetNode { partitionKeys } } }"""
    keys = graphql(webserver, q, {"k": {"path": ["landing_inventory"]}})["assetNodeOrError"]["partitionKeys"]
    assert keys[0] == f"{os.environ.get('FIRST_MONTH', '2016-04')}-01"
    assert all(k.endswith("-01") for k in keys)
