"""Adding a month retrains and re-reports with no manual step: dagster-daemon runs the landing sensor and
the automation conditions against a copy of the trained lake and instance (bounded wait)."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import dagster as dg
import pandas as pd

from pipeline.lake import DataLake
from pipeline.synth import WorldSpec, generate_world
from pipeline.warehouse import LEARNERS_NAME, Warehouse

ROOT = Path(__file__).resolve().parents[2]
DEADLINE_S = 1200


def _latest_ts(instance, key: str, partition: str | None = None) -> float:
    if partition is None:
        ev = instance.get_latest_materialization_event(dg.AssetKey(key))
        return ev.timestamp if ev is not None else 0.0
    records = instance.fetch_materializations(
        dg.AssetRecordsFilter(asset_key=dg.AssetKey(key), asset_partitions=[partition]), limit=1).records
    return records[0].timestamp if records else 0.0


def test_new_month_is_ingested_clustered_trained_and_reported(trained_lake, tmp_path):
    data_root, home = tmp_path / "lake", tmp_path / "home"
    shutil.copytree(trained_lake.data_root, data_root)
    shutil.copytree(trained_lake.dagster_home, home, ignore=shutil.ignore_patterns("*.lock"))
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\nrun_queue:\n  max_concurrent_runs: 1\n")
    env = {**os.environ, "DATA_ROOT": str(data_root), "DAGSTER_HOME": str(home), "PRESET": "ci",
           "SENSOR_INTERVAL_S": "5", "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    daemon_log = open(tmp_path / "daemon.log", "w")
    daemon = subprocess.Popen(["dagster-daemon", "run", "-w", str(ROOT / "workspace.yaml")], cwd=ROOT, env=env,
                              stdout=daemon_log, stderr=subprocess.STDOUT)
    os.environ["DAGSTER_HOME"] = str(home)
    try:
        with dg.DagsterInstance.get() as instance:
            report_before = _latest_ts(instance, "evaluation_report")
            headless_runs = {r.run_id for r in instance.get_runs()}
            time.sleep(20)  # the sensor's first tick must not re-ingest April (already materialised)
            new = [r.job_name for r in instance.get_runs() if r.run_id not in headless_runs]
            assert not new, f"nothing should run before a new month lands, got {new}"

            # a new month lands: May 2016 of the synthetic world, copied into the landing zone
            may = tmp_path / "may"
            generate_world(may, WorldSpec(start="2016-05", flights=40, days=3, seed=11, other_per_day=6.0))
            for sub in ("radar/2016-05", "gfs/2016-05"):
                shutil.copytree(may / "landing" / sub, data_root / "landing" / sub)
            for f in (may / "landing" / "metar").iterdir():
                shutil.copy2(f, data_root / "landing" / "metar" / f.name)
            dropped = time.time()

            deadline = time.monotonic() + DEADLINE_S
            while time.monotonic() < deadline:
                assert daemon.poll() is None, "dagster-daemon exited"
                runs = instance.get_runs()
                failed = [r for r in runs if r.status == dg.DagsterRunStatus.FAILURE]
                assert not failed, f"runs failed: {[(r.job_name, r.run_id) for r in failed]}"
                busy = [r for r in runs if not r.is_finished]
                clusters_ts = _latest_ts(instance, "trajectory_clusters")
                report_ts = _latest_ts(instance, "evaluation_report")
                keys = instance.get_dynamic_partitions("clusters")
                trained = [_latest_ts(instance, "cluster_policy", k) for k in keys]
                if (not busy and _latest_ts(instance, "enriched_trajectories", "2016-05-01") > dropped
                        and clusters_ts > dropped and trained and min(trained) > clusters_ts
                        and _latest_ts(instance, "one_policy") > clusters_ts and report_ts > max(trained)):
                    break
                time.sleep(5)
            else:
                raise TimeoutError(f"no new report within {DEADLINE_S} s; runs: "
                                   f"{[(r.job_name, r.status.value) for r in instance.get_runs()]}")
            assert report_ts > report_before
    finally:
        daemon.terminate()
        try:
            daemon.wait(timeout=60)
        except subprocess.TimeoutExpired:
            daemon.kill()
        daemon_log.close()
        os.environ.pop("DAGSTER_HOME", None)

    lake = DataLake(data_root)
    clustered = Warehouse(lake).clusters()
    may_flights = pd.read_parquet(lake.table_path("enriched_flights", "2016-05"))["flight_id"]
    assert len(may_flights) > 10 and set(may_flights) <= set(clustered["flight_id"])  # re-clustered with May
    assert (lake.report_dir() / "evaluation" / "report.html").stat().st_mtime > dropped
    # the retraining started each cluster with calibration flights from its April policy (warm start), and kept
    # the April policy in the history a rerun of May would start from again
    wh = Warehouse(lake)
    metas = {k: json.loads((wh.policy_dir("cluster_policy", k) / "policy.json").read_text())["meta"]
             for k in sorted(set(clustered["cluster_key"])) if wh.has_policy("cluster_policy", k)}
    assert all(m["months"] == ["2016-04", "2016-05"] for m in metas.values()), metas
    warm = {k: m for k, m in metas.items() if m["started_from"]["from"] == "previous_policy"}
    assert warm, {k: m["started_from"] for k, m in metas.items()}
    for k, m in warm.items():
        assert m["started_from"]["months"] == ["2016-04"]
        # April's discriminator and critic came with its policy, and May's are saved (and April's archived) beside
        assert m["started_from"]["learners"] is True and m["warm_learners"] is True, m["started_from"]
        assert all((v / LEARNERS_NAME).is_file() for v in wh.policy_versions("cluster_policy", k))
        assert [v.name for v in wh.policy_versions("cluster_policy", k)] == [k, "2016-04_2016-04_1"]
        assert m["stopping"]["rule"] == "held_out" and m["held_out_curve"][0]["step"] == 0
