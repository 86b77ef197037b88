"""Benchmark (accuracy): the route's calibrated forecast spec against the prior, and each stage of the stack
switched off in turn, scored on the test flights of one or more trained warehouses.

    .venv/bin/python bench/forecast_ablation.py R0 R1 R2 --preset paper
    .venv/bin/python bench/forecast_ablation.py DATA_ROOT --calibrate   # fit the spec anew first

For each warehouse the spec is its ``forecast_calibration`` record (``--calibrate``: fitted again on its
calibration flights here, ``pipeline.forecast.calibrate``); every variant — the calibrated spec, the prior
(``PRIOR_SPEC``, chosen on the synthetic paper month) and the calibrated spec with each stage of
``pipeline.forecast.spec.STAGES`` off — is evaluated on the test flights (``EvaluationConfig`` of ``--preset``),
the warehouses' runs pooled (e.g. one warehouse per training seed). Printed per variant: the consensus's 3-D
RMSE per M (km) and its mean over M minus the medoid's and the analogue's (m; negative = better), the pooled
runs' (``MultiModel-Forecast``) 80 % lateral, altitude and ETA coverage, their fair energy score per M (km), and
the share of runs and tracks with a point below the ground. The constants are never chosen here: the test flights
only score them. A lake without trained policies is reported and skipped (exit 0), so ``make bench`` runs on a
fresh checkout.
"""

from __future__ import annotations

import argparse

import pandas as pd

from pipeline.config import ConfigError, load_routes
from pipeline.evaluate.config import ANALOGUE, CONSENSUS, MEDOID, MULTI_MODEL_FORECAST, EvaluationConfig
from pipeline.evaluate.stage import evaluate_lake, route_specs
from pipeline.forecast.calibrate import calibrate_lake
from pipeline.forecast.spec import PRIOR_SPEC, STAGES
from pipeline.lake import DataLake, LakeError

SETTINGS = (CONSENSUS, MULTI_MODEL_FORECAST, MEDOID, ANALOGUE)


def _per_m(frame: pd.DataFrame, column: str, scale: float = 1.0, digits: int = 1) -> str:
    return "/".join(f"{v * scale:.{digits}f}" for v in frame.groupby("M")[column].mean())


def _variants(spec) -> dict:
    out = {"calibrated" if spec.source == "calibrated" else "route spec (prior)": spec, "prior": PRIOR_SPEC}
    for stage, changes in STAGES.items():
        off = spec.replace(**changes)
        if off != spec:
            out[f"no {stage}"] = off
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_roots", nargs="*", default=["data"], help="trained warehouses (default ./data)")
    ap.add_argument("--preset", default="quick", help="EvaluationConfig preset (default quick)")
    ap.add_argument("--calibrate", action="store_true", help="fit each route's spec on its calibration flights first")
    a = ap.parse_args()
    config = EvaluationConfig.from_preset(a.preset, settings=SETTINGS)
    rows: dict[str, list] = {}
    for root in a.data_roots:
        lake = DataLake(root)
        try:
            routes = load_routes(lake.routes_path)
            specs = ({r: c.spec for r, c in calibrate_lake(lake, routes, config).items()} if a.calibrate
                     else route_specs(lake, routes))
            if not specs:
                specs = {r.name: PRIOR_SPEC for r in routes}
            route = sorted(specs)[0]
            for name, spec in _variants(specs[route]).items():
                _, metrics, _, _, ensemble = evaluate_lake(lake, routes, config, specs={route: spec})
                rows.setdefault(name, []).append((metrics, ensemble))
        except (LakeError, ConfigError, FileNotFoundError) as exc:
            print(f"skipped {root}: {exc} (train a lake first: make demo)")
            continue
    if not rows:
        return
    print(f"{len(a.data_roots)} warehouse(s), preset {a.preset}, test flights only")
    print(f"{'variant':<32} {'consensus 3D km per M':<24} {'−medoid':>8} {'−analog':>8} {'lat80':>6} {'alt80':>6} "
          f"{'eta80':>6} {'ES km per M':<22} {'below':>6}")
    for name, parts in rows.items():
        metrics = pd.concat([m for m, _ in parts], ignore_index=True)
        ensemble = pd.concat([e for _, e in parts], ignore_index=True)
        by = {s: metrics[metrics["setting"].astype(str) == s] for s in SETTINGS}
        mean = {s: by[s].groupby("M")["rmse_3d_m"].mean().mean() for s in SETTINGS}
        pooled = ensemble[ensemble["setting"].astype(str) == MULTI_MODEL_FORECAST]
        forecast = metrics[metrics["setting"].astype(str).isin([CONSENSUS, MULTI_MODEL_FORECAST])]
        below = float((forecast["n_below_floor"] > 0).mean()) if "n_below_floor" in forecast else float("nan")
        print(f"{name:<32} {_per_m(by[CONSENSUS], 'rmse_3d_m', 1e-3, 2):<24} {mean[CONSENSUS] - mean[MEDOID]:>8.0f} "
              f"{mean[CONSENSUS] - mean[ANALOGUE]:>8.0f} {pooled['lateral_cover_80'].mean():>6.2f} "
              f"{pooled['alt_cover_80'].mean():>6.2f} {pooled['eta_cover_80'].mean():>6.2f} "
              f"{_per_m(pooled, 'fair_energy_score_m', 1e-3, 2):<22} {below:>6.3f}")


if __name__ == "__main__":
    main()
