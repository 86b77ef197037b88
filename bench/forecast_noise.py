"""Benchmark (accuracy): the forecast's sampling options on one trained warehouse, evaluation only.

For each ``LOG_STD:RHO:FLOOR[:ENVELOPE[:NEAR_LOG_STD:NEAR_RADIUS_KM[:TIME_SPREAD:ALT_SPREAD]]]`` (sampling log std
in normalised action units, step-to-step noise correlation, floor at the field's pressure altitude near the destination 0/1, runs
smoothed and flown within the airliner envelope 0/1 (default 1; with it the approach re-timing and the runs' timing
and altitude spread of the defaults, without them none), and the log std within NEAR_RADIUS_KM of the
destination (default: LOG_STD there too), and the runs' spread factors in number of steps and altitude about
their median (``pipeline.predict.spread``; default the forecast's)) the forecast settings are evaluated on the
warehouse's test flights (``EvaluationConfig`` of ``--preset``) and printed per setting: 3-D RMSE per M (km),
lateral, altitude and ETA coverage of the 10–90 % band, energy score per M (km) and the share of runs with an
implausible point; the first option is the baseline every later row's mean RMSE and energy score are divided by.
The policies are not retrained. docs/decisions.md has the sweeps that chose ``FORECAST_LOG_STD`` and the spread
factors.

    .venv/bin/python bench/forecast_noise.py DATA_ROOT 0.9:0:0:0 0.7:0:0 0.9:0:0:1:0.3:60 --preset paper

Without arguments: ``./data`` (``make demo``'s lake), the paper's 0.9 unconstrained against the forecast's (0.7,
−0.2 within 60 km, envelope, the default spread); ``MultiModel-Forecast`` is the two forecast settings' runs pooled; a lake without
trained policies is reported and skipped (exit 0), so ``make bench`` runs on a fresh checkout.
"""

from __future__ import annotations

import argparse
import zlib

import pandas as pd

from pipeline.config import load_routes
from pipeline.evaluate.config import (
    MULT_POLICIES_FORECAST,
    MULT_POLICIES_FORECAST_MEDIAN,
    MULTI_MODEL_FORECAST,
    ONE_POLICY_FORECAST,
    ONE_POLICY_FORECAST_MEDIAN,
    EvaluationConfig,
)
from pipeline.evaluate.plausibility import VIOLATIONS
from pipeline.evaluate.stage import evaluate_lake
from pipeline.lake import DataLake

SETTINGS = (MULT_POLICIES_FORECAST, MULT_POLICIES_FORECAST_MEDIAN, ONE_POLICY_FORECAST, ONE_POLICY_FORECAST_MEDIAN,
            MULTI_MODEL_FORECAST)


def _per_m(frame: pd.DataFrame, column: str, scale: float = 1.0, digits: int = 1) -> str:
    return "/".join(f"{v * scale:.{digits}f}" for v in frame.groupby("M")[column].mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_root", nargs="?", default="data", help="a lake with trained policies (default ./data)")
    ap.add_argument("options", nargs="*", default=["0.9:0:0:0", "0.7:0:0:1:-0.2:60"],
                    help="LOG_STD:RHO:FLOOR[:ENVELOPE[:NEAR_LOG_STD:NEAR_RADIUS_KM[:TIME_SPREAD:ALT_SPREAD]]] (the first "
                         "is the baseline; "
                         "default the paper's 0.9:0:0:0 against the forecast's 0.7:0:0:1:-0.2:60)")
    ap.add_argument("--preset", default="quick", help="EvaluationConfig preset (default quick)")
    ap.add_argument("--cross-fit", action="store_true",
                    help="also choose an option on one half of the test flights (80 %% lateral coverage nearest 0.80, "
                         "mean over M; of --cross-fit-setting) and print the other half's scores, both ways")
    ap.add_argument("--cross-fit-setting", default=MULTI_MODEL_FORECAST, choices=(MULT_POLICIES_FORECAST,
                    ONE_POLICY_FORECAST, MULTI_MODEL_FORECAST),
                    help=f"the ensemble the cross-fit chooses by (default {MULTI_MODEL_FORECAST}, the forecast's)")
    a = ap.parse_args()
    lake = DataLake(a.data_root)
    if not any(lake.asset_dir("models").glob("*/*/policy.pt")):
        print(f"skipped: no trained policies under {lake.root} (run make demo, or pass a trained DATA_ROOT)")
        return
    routes = load_routes(lake.routes_path)
    rows, base, per_flight = [], {}, []
    for option in a.options:
        try:
            parts = [float(x) for x in option.split(":")]
        except ValueError:
            parts = []
        if len(parts) not in (3, 4, 6, 8):
            raise SystemExit(f"option {option!r}: expected "
                             "LOG_STD:RHO:FLOOR[:ENVELOPE[:NEAR_LOG_STD:NEAR_RADIUS_KM[:TIME_SPREAD:ALT_SPREAD]]]")
        log_std, rho, floor = parts[:3]
        envelope = parts[3] if len(parts) > 3 else 1.0
        near_log_std, near_km = (parts[4], parts[5]) if len(parts) >= 6 else (None, 60.0)
        spread = ({"forecast_time_spread": parts[6], "forecast_alt_spread": parts[7]} if len(parts) == 8 else
                  {} if envelope else {"forecast_time_spread": 1.0, "forecast_alt_spread": 1.0})
        cfg = EvaluationConfig.from_preset(a.preset, settings=SETTINGS, forecast_log_std=log_std,
                                           forecast_noise_correlation=rho, forecast_floor=bool(floor),
                                           forecast_envelope=bool(envelope), forecast_approach=bool(envelope),
                                           forecast_near_log_std=near_log_std,
                                           forecast_near_radius_m=near_km * 1000.0, **spread)
        _, metrics, _, _, ensemble = evaluate_lake(lake, routes, cfg)
        per_flight.append(ensemble[ensemble["setting"] == a.cross_fit_setting].assign(option=option))
        for setting, g in metrics.groupby("setting"):
            e = ensemble[ensemble["setting"] == setting]
            rmse, energy = float(g["rmse_3d_m"].mean()), float(e["energy_score_m"].mean())
            base.setdefault(setting, (rmse, energy))
            rows.append({"option": option, "setting": setting, "rmse_km": _per_m(g, "rmse_3d_m", 1e-3),
                         "rmse_ratio": round(rmse / base[setting][0], 3),
                         "lateral_80": _per_m(e, "lateral_cover_80", digits=2),
                         "alt_80": _per_m(e, "alt_cover_80", digits=2),
                         "eta_80": _per_m(e, "eta_cover_80", digits=2),
                         "energy_km": _per_m(e, "energy_score_m", 1e-3, digits=3),
                         "energy_ratio": round(energy / base[setting][1], 3),
                         "runs_violating": round(float((g[list(VIOLATIONS)].sum(axis=1) > 0).mean()), 3)})
        print(f"done {option}", flush=True)
    print(pd.DataFrame(rows).to_string(index=False))
    if a.cross_fit:
        cross_fit(pd.concat(per_flight, ignore_index=True), a.cross_fit_setting)


def cross_fit(ensemble: pd.DataFrame, setting: str) -> None:
    """Choose the option on one half of the flights by coverage, score it on the other half (and vice versa)."""
    e = ensemble.assign(fold=ensemble["flight_id"].astype(str).map(lambda f: zlib.crc32(f.encode()) % 2))
    held = []
    for fold in (0, 1):
        cal = e[e["fold"] != fold]
        miss = cal.groupby(["option", "M"])["lateral_cover_80"].mean().sub(0.8).abs().groupby("option").mean()
        best = miss.idxmin()
        print(f"flights of fold {fold}: option chosen on the other fold: {best} (mean |coverage − 0.80| {miss[best]:.3f})")
        held.append(e[(e["fold"] == fold) & (e["option"] == best)])
    out = pd.concat(held)
    print(f"cross-fitted {setting} per M: 80 % lateral coverage", _per_m(out, "lateral_cover_80", digits=3),
          "| energy score (km)", _per_m(out, "energy_score_m", 1e-3, digits=3))


if __name__ == "__main__":
    main()
