"""Run the whole pipeline headless, stage by stage, with ``dagster job execute`` against one DAGSTER_HOME.

    python -m assets.run_pipeline [--data-root DATA] [--preset paper|quick|ci]

Order (one partitions definition per job, dagster-notes §1.5/§2.3): ``ingest_job`` over the landing months
as one single-run range → ``clustering_job`` (registers the cluster partitions) → ``cluster_training_job``
once per cluster key → ``one_policy_job`` → ``evaluation_job``. When the landing zone is empty the default
synthetic world is generated first (``python -m pipeline.synth``; the tiny world for ``--preset ci``).
Every run is recorded in the persistent instance, so ``dagster dev`` shows them afterwards.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from pipeline.lake import DataLake, partition_key_of_month

DEFINITIONS_MODULE = "assets.definitions"
STAGES = ("ingest", "clustering", "cluster_training", "one_policy", "evaluation")


def ensure_dagster_home(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    cfg = path / "dagster.yaml"
    if not cfg.exists():
        cfg.write_text(
            "# Persistent local instance for headless runs and `dagster dev` (see README).\n"
            "telemetry:\n  enabled: false\n"
            "concurrency:\n  pools:\n    default_limit: 1\n"
        )
    return path


def generate_default_world(data_root: Path, preset: str) -> None:
    cmd = [sys.executable, "-m", "pipeline.synth", "--out", str(data_root)]
    if preset == "ci":
        cmd.append("--tiny")
    print(f"[run_pipeline] landing zone empty: generating the synthetic world: {' '.join(cmd)}", flush=True)
    subprocess.run(cmd, check=True)


def dagster_job(job: str, env: dict, tags: dict | None = None) -> None:
    cmd = ["dagster", "job", "execute", "-m", DEFINITIONS_MODULE, "-j", job]  # in-process executor (definitions)
    if tags:
        cmd += ["--tags", json.dumps(tags)]
    t0 = time.monotonic()
    print(f"[run_pipeline] {' '.join(cmd)}", flush=True)
    bin_dir = Path(sys.executable).parent
    env = {**env, "PATH": f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"}
    proc = subprocess.run(cmd, env=env)
    if proc.returncode != 0:
        raise SystemExit(f"[run_pipeline] {job} failed (exit {proc.returncode}); see the log above")
    print(f"[run_pipeline] {job} done in {time.monotonic() - t0:.1f} s", flush=True)


def cluster_keys(dagster_home: Path) -> list[str]:
    import dagster as dg

    from assets.partitions import CLUSTERS

    os.environ["DAGSTER_HOME"] = str(dagster_home)
    with dg.DagsterInstance.get() as instance:
        return list(instance.get_dynamic_partitions(CLUSTERS.name))


def defined_jobs(env: dict) -> set[str]:
    code = "import assets.definitions as d; print(' '.join(j.name for j in d.defs.get_repository_def().get_all_jobs()))"
    out = subprocess.run([sys.executable, "-W", "ignore", "-c", code], env=env, capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-root", default=os.environ.get("DATA_ROOT", "data"), help="DATA_ROOT (default ./data)")
    ap.add_argument("--preset", default=os.environ.get("PRESET", "paper"), choices=["paper", "quick", "ci"])
    ap.add_argument("--dagster-home", default=os.environ.get("DAGSTER_HOME", ".dagster_home"),
                    help="persistent Dagster instance folder (default ./.dagster_home)")
    ap.add_argument("--stages", default=",".join(STAGES),
                    help=f"comma-separated subset of {','.join(STAGES)} (default: all, in order)")
    args = ap.parse_args(argv)
    stages = [x.strip() for x in args.stages.split(",") if x.strip()]
    unknown = set(stages) - set(STAGES)
    if unknown:
        ap.error(f"unknown stage(s) {sorted(unknown)}; choose from {STAGES}")

    data_root = Path(args.data_root).expanduser().resolve()
    dagster_home = ensure_dagster_home(Path(args.dagster_home).expanduser().resolve())
    data_root.mkdir(parents=True, exist_ok=True)
    lake = DataLake(data_root)
    if lake.landing_is_empty():
        generate_default_world(data_root, args.preset)
    months = [m for m in lake.landing_months() if lake.is_month_complete(m)]
    if not months:
        raise SystemExit(f"[run_pipeline] no complete month (radar + GRIB2 + METAR) under {lake.landing}")
    env = {**os.environ, "DATA_ROOT": str(data_root), "PRESET": args.preset, "DAGSTER_HOME": str(dagster_home)}
    jobs = defined_jobs(env)
    t0 = time.monotonic()

    jobs = {j for j in jobs if j.removesuffix("_job") in stages}
    if "ingest_job" in jobs:
        dagster_job("ingest_job", env, {
            "dagster/asset_partition_range_start": partition_key_of_month(months[0]),
            "dagster/asset_partition_range_end": partition_key_of_month(months[-1]),
        })
    if "clustering_job" in jobs:
        dagster_job("clustering_job", env)
    if "cluster_training_job" in jobs:
        for key in cluster_keys(dagster_home):
            dagster_job("cluster_training_job", env, {"dagster/partition": key})
    for job in ("one_policy_job", "evaluation_job"):
        if job in jobs:
            dagster_job(job, env)

    print(f"[run_pipeline] pipeline finished in {time.monotonic() - t0:.0f} s (preset {args.preset})")
    print(f"[run_pipeline] outputs:   {lake.warehouse}")
    reports = sorted(lake.report_dir().glob("**/*.html")) if lake.report_dir().is_dir() else []
    for r in reports:
        print(f"[run_pipeline] report:    {r}")
    print(f"[run_pipeline] instance:  {dagster_home}  (open the UI: DAGSTER_HOME={dagster_home} dagster dev)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
