"""Run the whole pipeline headless, stage by stage, with ``dagster job execute`` against one DAGSTER_HOME.

    python -m assets.run_pipeline [--data-root DATA] [--preset paper|quick|ci] [--stages ingest,clustering]

Order (one partitions definition per job): ``ingest_job`` over the landing months as one single-run range
(the months between without radar files are gaps: every asset skips them, the run lists them) →
``clustering_job`` (registers the cluster partitions) → ``cluster_training_job`` once per cluster key →
``one_policy_job`` → ``evaluation_job``. When the landing zone is empty the default synthetic world is
generated first (``python -m pipeline.synth``; the tiny world for ``--preset ci``).

Weather is optional. A lake with surveillance files alone (no GRIB, no METAR, or neither, for some or all
months) runs every stage: the months without GRIB are enriched without the six NOAA features, those without
METAR without the five destination METAR features (each month's ``enriched_trajectories`` record says which),
and the model stages use the features present in every month they read: without GRIB the policies' state has no
NOAA block and the rollouts look up no weather, without METAR OnePolicy has no METAR block and the destination's
ground floor is its field elevation. The runner says so before it starts, and the report says which inputs were
absent. ``--stages ingest,clustering`` runs the ingest and the clustering alone; ``tracks_job`` and
``track_clustering_job`` remain the weather-free subsets of them (for the UI).

The terminal gets one line per stage (elapsed time and the key counts) and each warning once; Dagster's full
log goes to ``DAGSTER_HOME/logs/run_pipeline-<time>.log``, whose path is printed. Every run is recorded in the
persistent instance, so ``dagster dev`` shows them afterwards.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from pipeline.gail.config import CONFIGURATIONS
from pipeline.lake import WEATHER_SOURCES, DataLake, partition_key_of_month
from pipeline.landing import describe_months, month_span
from pipeline.presets import PRESET_NAMES

DEFINITIONS_MODULE = "assets.definitions"
STAGES = ("ingest", "clustering", "cluster_training", "one_policy", "evaluation")
WEATHER_FREE_STAGES = ("ingest", "clustering")
"""The stages whose weather-free subsets are jobs of their own (``tracks_job``, ``track_clustering_job``)."""
_DAGSTER_LINE = re.compile(r" - (WARNING|ERROR|CRITICAL) - ")
_NOISE = ("BetaWarning", "PreviewWarning", "SupersessionWarning", "ExperimentalWarning", "return fn(",
          "spec = AssetCheckSpec(", "dagster._check.CheckError")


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


@dataclass
class Console:
    """One line per stage on the terminal; everything Dagster prints goes to ``log_path``."""

    log_path: Path
    seen: set

    def say(self, text: str) -> None:
        print(f"[run_pipeline] {text}", flush=True)
        with open(self.log_path, "a") as fh:
            fh.write(f"[run_pipeline] {text}\n")

    def warn_once(self, line: str) -> None:
        msg = line.split(" - ", 5)[-1].strip() if " - " in line else line.strip()
        if msg and msg not in self.seen:
            self.seen.add(msg)
            print(f"[run_pipeline]   warning: {msg[:300]}", flush=True)


def generate_default_world(data_root: Path, preset: str, console: Console) -> None:
    cmd = [sys.executable, "-m", "pipeline.synth", "--out", str(data_root)]
    if preset == "ci":
        cmd.append("--tiny")
    console.say(f"landing zone empty: generating the synthetic world ({' '.join(cmd[1:])})")
    with open(console.log_path, "a") as fh:
        subprocess.run(cmd, check=True, stdout=fh, stderr=subprocess.STDOUT)


def dagster_job(job: str, env: dict, console: Console, tags: dict | None = None, label: str = "") -> float:
    """Run one job; its output goes to the log, its warnings (once each) and one summary line to the terminal."""
    cmd = ["dagster", "job", "execute", "-m", DEFINITIONS_MODULE, "-j", job]  # in-process executor (definitions)
    if tags:
        cmd += ["--tags", json.dumps(tags)]
    t0 = time.monotonic()
    bin_dir = Path(sys.executable).parent
    env = {**env, "PATH": f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"}
    tail: list[str] = []
    with open(console.log_path, "a") as log:
        log.write(f"\n$ {' '.join(cmd)}\n")
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for line in proc.stdout:
            log.write(line)
            tail = (tail + [line.rstrip()])[-40:]
            if _DAGSTER_LINE.search(line) and not any(n in line for n in _NOISE):
                console.warn_once(line)
        rc = proc.wait()
    seconds = time.monotonic() - t0
    if rc != 0:
        print("\n".join(tail[-25:]), file=sys.stderr)
        raise SystemExit(f"[run_pipeline] {job} failed (exit {rc}) after {seconds:.0f} s; full log: {console.log_path}")
    console.say(f"{job} done in {seconds:.1f} s{label}")
    return seconds


def _instance(dagster_home: Path):
    import dagster as dg

    return dg.DagsterInstance.from_config(str(dagster_home))


def cluster_keys(dagster_home: Path) -> list[str]:
    from assets.partitions import CLUSTERS

    with _instance(dagster_home) as instance:
        return list(instance.get_dynamic_partitions(CLUSTERS.name))


def latest_metadata(dagster_home: Path, asset: str) -> dict:
    """The latest materialisation's metadata of ``asset`` as plain values ({} if none)."""
    import dagster as dg

    with _instance(dagster_home) as instance:
        event = instance.get_latest_materialization_event(dg.AssetKey(asset))
    if event is None or event.asset_materialization is None:
        return {}
    return {k: getattr(v, "value", v) for k, v in event.asset_materialization.metadata.items()}


CHECK_HISTORY = 200
"""Evaluations of a check searched for a partition's latest (``failed_check_note``)."""


def failed_check_note(dagster_home: Path, asset: str, check: str, partition: str | None = None) -> str | None:
    """A note naming the latest evaluation of ``asset``'s check ``check`` (of ``partition``, for a partitioned
    asset) where it failed without blocking (a warning: the stages after it ran), with its reach fraction where it
    has one; None where it passed or never ran."""
    import dagster as dg

    key = dg.AssetCheckKey(dg.AssetKey(asset), check)
    with _instance(dagster_home) as instance:
        if partition is None:
            record = instance.get_latest_asset_check_evaluation_record(key)
        else:  # newest first; a planned check that never ran has no evaluation
            history = instance.event_log_storage.get_asset_check_execution_history(key, limit=CHECK_HISTORY)
            record = next((r for r in history if r.partition == partition and r.event is not None
                           and hasattr(r.event.dagster_event.event_specific_data, "passed")), None)
    evaluation = None if record is None or record.event is None else record.event.dagster_event.event_specific_data
    if evaluation is None or evaluation.passed or evaluation.severity != dg.AssetCheckSeverity.WARN:
        return None
    reach = getattr(evaluation.metadata.get("reach_fraction"), "value", None)
    where = f" ({record.partition})" if getattr(record, "partition", None) else ""
    return (f"check {check}{where} failed with a warning"
            + (f": {reach:.0%} of the deterministic rollouts reach the destination" if isinstance(reach, float) else "")
            + "; the stages after it ran, and the report measures the policy")


def _some_absent(inputs) -> bool:
    """Whether an inputs description (``pipeline.inputs.InputSet.describe``) names an absent source: the stage
    line shows the inputs only then (the paper's full configuration needs no word)."""
    return isinstance(inputs, str) and any(part.strip().startswith("no ") for part in inputs.split(";"))


def _summary(dagster_home: Path, job: str) -> tuple[str, list[str]]:
    """(the key counts of a finished stage for its summary line, the stage's notes: months skipped, routes
    without a kept flight or a test set, routes not evaluated, one line each)."""
    md = {a: latest_metadata(dagster_home, a) for a in {
        "ingest_job": ("landing_inventory", "flights", "trajectories", "enriched_trajectories"),
        "tracks_job": ("landing_inventory", "flights", "trajectories"),
        "clustering_job": ("train_test_split", "trajectory_clusters", "cluster_classifier"),
        "track_clustering_job": ("train_test_split", "trajectory_clusters"),
        "one_policy_job": ("one_policy",), "evaluation_job": ("predictions",)}.get(job, ())}
    parts, notes = [], []
    absent = md.get("landing_inventory", {}).get("months_absent")
    if absent:
        ingested = md["landing_inventory"].get("months_ingested") or []
        parts.append(f"{len(ingested)} month(s) ingested, {len(absent)} skipped without radar files: "
                     f"{describe_months(absent)}")
    if "flights" in md:
        parts.append(f"{md['flights'].get('flights_kept', '?')} of {md['flights'].get('flights_in', '?')} flights kept")
        for months in (md["flights"].get("routes_without_kept_flights") or {}).values():
            notes += list(months.values())
    if "trajectories" in md:
        parts.append(f"{md['trajectories'].get('rows_out', '?')} trajectory points")
    if _some_absent(md.get("enriched_trajectories", {}).get("inputs")):
        parts.append(f"inputs {md['enriched_trajectories']['inputs']}")
    if _some_absent(md.get("one_policy", {}).get("inputs")):
        parts.append(f"OnePolicy inputs {md['one_policy']['inputs']}")
    split = md.get("train_test_split", {})
    if split.get("held_out"):
        parts.append("held out " + ", ".join(f"{r} {v['test']} of {v['flights']}"
                                             + (f" (and {v['calibration']} for calibration)"
                                                if "calibration" in v else "")
                                             for r, v in split["held_out"].items()))
    notes += list((split.get("routes_without_flights") or {}).values())
    notes += list((split.get("routes_without_test_set") or {}).values())
    if "trajectory_clusters" in md:
        names = md["trajectory_clusters"].get("cluster_names") or {}
        sizes = md["trajectory_clusters"].get("cluster_sizes") or {}
        parts.append("clusters " + ", ".join(f"{k} ({sizes.get(k, '?')}{': ' + names[k] if k in names else ''})"
                                             for k in sizes))
    if "cluster_classifier" in md and "accuracy_mean" in md["cluster_classifier"]:
        parts.append(f"classifier accuracy {md['cluster_classifier']['accuracy_mean']:.3f}")
        skipped = md["cluster_classifier"].get("heldout_accuracy_skipped")
        if skipped:
            parts.append(f"held-out classifier accuracy skipped for {skipped} route(s) without test flights")
    reached = md.get("one_policy", {}).get("reached_fraction")
    if isinstance(reached, float) and math.isfinite(reached):
        parts.append(f"{reached:.0%} of the last iteration's finished training episodes reached the destination")
    if "predictions" in md and "rows" in md["predictions"]:
        parts.append(f"{md['predictions']['rows']} predicted points")
        if _some_absent(md["predictions"].get("inputs")):
            parts.append(f"inputs {md['predictions']['inputs']}")
        why = md["predictions"].get("routes_skipped_why") or {}
        if why:
            parts.append(f"{len(why)} route(s) not evaluated")
            notes += [f"not evaluated: {w}" for w in why.values()]
    return ((" — " + "; ".join(parts)) if parts else ""), notes


def _say_summary(console: Console, dagster_home: Path, job: str) -> None:
    counts, notes = _summary(dagster_home, job)
    if counts:
        console.say(f"  {counts.removeprefix(' — ')}")
    for note in notes:
        console.say(f"  note: {note}")


def plan_months(lake: DataLake, stages: list[str], weather_source: str) -> tuple[list[str], bool, list[str]]:
    """(months to ingest, weather-free?, notes). Raises SystemExit when no month has radar files.

    The ingest runs over one range from the first to the last month with radar files; the months between
    without radar files are gaps in the archive, skipped by every asset and listed in the notes. A month without
    GRIB or METAR is no obstacle (module doc): ``weather-free`` is True when some month lacks one, and the notes
    say which months and what the stages then leave out."""
    months = lake.landing_months()
    no_radar = [m for m in months if not lake.radar_files(m)]
    months = [m for m in months if m not in no_radar]
    if not months:
        raise SystemExit(f"[run_pipeline] no month with radar files under {lake.landing / 'radar'}")
    gaps = [m for m in month_span(months[0], months[-1]) if m not in set(months)]
    notes = [f"{m}: no radar files in {lake.radar_dir(m)}; month skipped" for m in no_radar if m not in set(gaps)]
    if gaps:
        notes.append(f"months without radar files under {lake.landing / 'radar'}, skipped: {describe_months(gaps)}; "
                     f"ingesting {len(months)} month(s): {describe_months(months)}")
    gaps = {m: lake.missing_sources(m, weather_source) for m in months}
    gaps = {m: g for m, g in gaps.items() if g}
    if not gaps:
        return months, False, notes
    from pipeline.landing import inventory_month

    why = "; ".join(f"{m}: {inventory_month(lake, m, weather_source, digests=False).describe_missing(lake)}" for m in gaps)
    no_grib = [m for m, g in gaps.items() if "weather" in g]
    no_metar = [m for m, g in gaps.items() if "metar" in g]
    gets = []
    if no_grib:
        gets.append(f"no GRIB in {describe_months(no_grib)}: those months are enriched without the six NOAA "
                    "features, and the policies' state has no NOAA block (no weather look-up) unless every month "
                    "read has GRIB")
    if no_metar:
        gets.append(f"no METAR in {describe_months(no_metar)}: those months are enriched without the five METAR "
                    "features, OnePolicy has no METAR block and the destination's ground floor is its field "
                    "elevation unless every month read has METAR")
    return months, True, notes + [f"weather-free run ({'; '.join(gets)}): {why}"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-root", default=os.environ.get("DATA_ROOT", "data"), help="DATA_ROOT (default ./data)")
    ap.add_argument("--preset", default=os.environ.get("PRESET", "paper"), choices=PRESET_NAMES)
    ap.add_argument("--dagster-home", default=os.environ.get("DAGSTER_HOME", ".dagster_home"),
                    help="persistent Dagster instance folder (default ./.dagster_home)")
    ap.add_argument("--weather-source", default=os.environ.get("WEATHER_SOURCE") or "gfs", choices=WEATHER_SOURCES,
                    help="where the weather features come from: landing/gfs (default) or landing/era5")
    ap.add_argument("--configuration", default=os.environ.get("TRAINING_CONFIGURATION") or "paper",
                    choices=tuple(CONFIGURATIONS),
                    help="training configuration: paper (the paper's fixed σ, default) or learned_std (learned σ)")
    ap.add_argument("--stages", default=",".join(STAGES),
                    help=f"comma-separated subset of {','.join(STAGES)} (default: all, in order)")
    args = ap.parse_args(argv)
    stages = [x.strip() for x in args.stages.split(",") if x.strip()]
    unknown = set(stages) - set(STAGES)
    if unknown:
        ap.error(f"unknown stage(s) {sorted(unknown)}; choose from {STAGES}")

    data_root = Path(args.data_root).expanduser().resolve()
    dagster_home = ensure_dagster_home(Path(args.dagster_home).expanduser().resolve())
    (dagster_home / "logs").mkdir(exist_ok=True)
    console = Console(dagster_home / "logs" / f"run_pipeline-{time.strftime('%Y%m%dT%H%M%S')}.log", set())
    console.say(f"full Dagster log: {console.log_path}")
    data_root.mkdir(parents=True, exist_ok=True)
    lake = DataLake(data_root)
    if lake.landing_is_empty():
        generate_default_world(data_root, args.preset, console)
    months, weather_free, notes = plan_months(lake, stages, args.weather_source)
    for note in notes:
        console.say(note)
    env = {**os.environ, "DATA_ROOT": str(data_root), "PRESET": args.preset, "DAGSTER_HOME": str(dagster_home),
           "WEATHER_SOURCE": args.weather_source, "TRAINING_CONFIGURATION": args.configuration}
    t0 = time.monotonic()
    month_range = {"dagster/asset_partition_range_start": partition_key_of_month(months[0]),
                   "dagster/asset_partition_range_end": partition_key_of_month(months[-1])}

    if "ingest" in stages:
        job = "ingest_job"
        dagster_job(job, env, console, month_range, label=f" ({months[0]}…{months[-1]})" if len(months) > 1 else
                    f" ({months[0]})")
        _say_summary(console, dagster_home, job)
    if "clustering" in stages:
        job = "clustering_job"
        dagster_job(job, env, console)
        _say_summary(console, dagster_home, job)
    if "cluster_training" in stages:
        keys = cluster_keys(dagster_home)
        for i, key in enumerate(keys, start=1):
            dagster_job("cluster_training_job", env, console, {"dagster/partition": key}, label=f" ({key}, {i}/{len(keys)})")
            note = failed_check_note(dagster_home, "cluster_policy", "cluster_policy_reaches_destination", key)
            if note:
                console.say(f"  note: {note}")
    for stage in ("one_policy", "evaluation"):
        if stage in stages:
            dagster_job(f"{stage}_job", env, console)
            _say_summary(console, dagster_home, f"{stage}_job")
            note = failed_check_note(dagster_home, "one_policy", "one_policy_reaches_destination") \
                if stage == "one_policy" else None
            if note:
                console.say(f"  note: {note}")

    console.say(f"pipeline finished in {time.monotonic() - t0:.0f} s (preset {args.preset})")
    console.say(f"outputs:   {lake.warehouse}")
    reports = sorted(lake.report_dir().glob("**/*.html")) if lake.report_dir().is_dir() else []
    for r in reports:
        console.say(f"report:    {r}")
    console.say(f"instance:  {dagster_home}  (open the UI: DAGSTER_HOME={dagster_home} dagster dev)")
    console.say(f"full log:  {console.log_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
