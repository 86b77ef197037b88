"""The cluster classifier's accuracy per M and input on a clustered lake, with METAR and with METAR removed.

    python bench/classifier_inputs.py [--data-root DATA] [--preset quick]

Needs ``ingest`` and ``clustering`` materialised (``python -m assets.run_pipeline --stages ingest,clustering``); a
lake without them is reported and skipped (exit 0), so ``make bench`` runs on a fresh checkout. Scores the
``cluster_classifier`` asset's classifier on the test flights through the evaluation's own path
(``load_test_sets``, ``build_starts``: METAR = the report in force at t0 + the mean training duration). The second
table trains the route's classifier again, in memory, on the same flights with the METAR columns dropped (a lake
without METAR) and scores the same starts without them. Nothing is written to the lake.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from pipeline.cluster.classifier import train_cluster_classifier
from pipeline.cluster.config import ClusterConfig
from pipeline.cluster.runway_in_use import cluster_directions, landings_table
from pipeline.config import ConfigError, load_routes
from pipeline.evaluate.classifier_table import classifier_accuracy
from pipeline.evaluate.config import EvaluationConfig
from pipeline.evaluate.inputs import load_test_sets
from pipeline.features import METAR_FEATURES, POSITION_FEATURES
from pipeline.lake import DataLake, LakeError
from pipeline.warehouse import ENRICHED_FLIGHTS, TRAJECTORIES, MissingTableError, Warehouse


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-root", default="data", help="a clustered lake (default ./data)")
    ap.add_argument("--preset", default="quick")
    args = ap.parse_args()
    lake = DataLake(args.data_root)
    wh, config = Warehouse(lake), ClusterConfig.from_preset(args.preset)
    try:
        clusters, split, summary = wh.clusters(), wh.split(), wh.cluster_summary()
        flights = wh.read_months(ENRICHED_FLIGHTS)
        tracks = wh.read_months(TRAJECTORIES, ["flight_id", "route", "step", "time_s", *POSITION_FEATURES])
        routes = load_routes(lake.routes_path)
    except (LakeError, ConfigError, MissingTableError, FileNotFoundError) as exc:
        print(f"skipped {args.data_root}: {exc} (materialise ingest and clustering first)")
        return
    without = {}
    for route, rc in clusters.groupby("route"):
        rt = tracks[tracks["route"] == route]
        kwargs = {"landings": landings_table(rc, rt), "tracks": rt,
                  "directions": cluster_directions(summary.get(route), sorted(set(rc["cluster_key"])), config.landing_gap_deg)}
        no_metar = flights[flights["route"] == route].drop(columns=[c for c in METAR_FEATURES if c in flights])
        t = time.perf_counter()
        clf = train_cluster_classifier(no_metar, rc, split, config, **kwargs)
        print(f"{route} without METAR: trained in {time.perf_counter() - t:.1f} s; inputs {clf.metrics['inputs']}, "
              f"runway in use {clf.runway.n_last} landings within {clf.runway.window_s / 3600:g} h")
        without[str(route)] = clf
    fractions = EvaluationConfig().start_fractions
    inputs = load_test_sets(lake, routes, None)
    with_metar = classifier_accuracy(inputs.tests, fractions)
    tests = [dataclasses.replace(t, classifier=without[t.route.name],
                                 flights=t.flights.drop(columns=[c for c in METAR_FEATURES if c in t.flights]))
             for t in inputs.tests]
    no_metar = classifier_accuracy(tests, fractions)
    cols = ["route", "M", "n_flights", "metar", "runway", "track", "combined", "no_metar", "prior", "used", "inputs"]
    print("\nWith METAR (accuracy on the test flights):")
    print(with_metar[cols].to_string(index=False, float_format="%.3f"))
    print("\nMETAR removed from the lake (trained and scored without it):")
    print(no_metar[cols].to_string(index=False, float_format="%.3f"))
    a, b = with_metar.set_index(["route", "M"]), no_metar.set_index(["route", "M"])
    print("\nTargets per (route, M): combined ≥ METAR only; loss without METAR (combined − runway in use + flown "
          "track) < half today's loss (METAR only − majority)")
    for idx in a.index:
        loss_new = a.loc[idx, "combined"] - b.loc[idx, "used"]
        loss_old = a.loc[idx, "metar"] - a.loc[idx, "prior"]
        print(f"  {idx}: combined {a.loc[idx, 'combined']:.3f} vs METAR {a.loc[idx, 'metar']:.3f} "
              f"({'ok' if a.loc[idx, 'combined'] >= a.loc[idx, 'metar'] else 'MISSED'}); without METAR loses "
              f"{loss_new:+.3f} vs today's {loss_old:+.3f} "
              f"({'ok' if loss_new < 0.5 * loss_old or np.isclose(loss_old, 0) and loss_new <= 0 else 'MISSED'})")


if __name__ == "__main__":
    main()
