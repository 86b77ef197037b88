"""``python -m pipeline.predict``: predict one flight and write GeoJSON / KML / CSV (and a PNG with --plot).

Examples::

    python -m pipeline.predict --route LEBL-LEMD --takeoff 2016-04-12T10:00Z \\
        --metar "LEMD 121100Z 19012KT 9999 FEW030 15/05 Q1015" --out predictions/flight --plot
    python -m pipeline.predict --route LEBL-LEMD --time 2016-04-12T10:20Z --lon -1.2 --lat 40.9 --alt-m 9500 \\
        --features 190,12,29.97,6.21,0 --runs 50 --out predictions/tactical
"""

from __future__ import annotations

import argparse
import os
import sys

import pandas as pd

from pipeline.config import ConfigError
from pipeline.predict.api import PredictionError, StartState, predict_flight
from pipeline.predict.estimators import ESTIMATORS
from pipeline.predict.export import write_outputs
from pipeline.predict.settings import (
    FORECAST_ENVELOPE,
    FORECAST_FLOOR,
    FORECAST_MULTI_MODEL,
    FORECAST_NOISE_CORRELATION,
    MULT_POLICIES,
    ONE_POLICY,
)
from pipeline.predict.weather import WeatherInputError


def _time_s(text: str) -> float:
    try:
        ts = pd.Timestamp(text)
    except ValueError:
        raise PredictionError(f"cannot read time {text!r} (use ISO 8601, e.g. 2016-04-12T10:00Z)") from None
    ts = ts.tz_localize("UTC") if ts.tzinfo is None else ts.tz_convert("UTC")
    return ts.value / 1e9


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m pipeline.predict", description=__doc__.split("\n\n")[0])
    p.add_argument("--data-root", default=os.environ.get("DATA_ROOT", "data"), help="data lake root (DATA_ROOT)")
    p.add_argument("--route", required=True, help="route name from routes.yaml, e.g. LEBL-LEMD")
    when = p.add_mutually_exclusive_group(required=True)
    when.add_argument("--takeoff", help="pre-tactical: take-off time (UTC, ISO 8601)")
    when.add_argument("--time", help="tactical: time of the current state (UTC, ISO 8601)")
    p.add_argument("--lon", type=float, help="tactical: current longitude (deg)")
    p.add_argument("--lat", type=float, help="tactical: current latitude (deg)")
    p.add_argument("--alt-m", type=float, help="tactical: current pressure altitude (m)")
    p.add_argument("--elapsed-s", type=float, help="tactical: seconds since take-off (default: from the medoid)")
    wx = p.add_mutually_exclusive_group(required=True)
    wx.add_argument("--metar", help="destination forecast as a METAR/TAF-like string")
    wx.add_argument("--features", help="five numbers: wind_dir_deg,wind_speed_kt,altimeter_inhg,visibility_mi,gust_kt")
    p.add_argument("--setting", choices=(MULT_POLICIES, ONE_POLICY), default=MULT_POLICIES)
    p.add_argument("--estimator", choices=ESTIMATORS, default=None,
                   help="the single track to hand out (default: the one the evaluation scored best)")
    p.add_argument("--paper-noise", action="store_true",
                   help="sample the runs with the policy's own log std (the paper's e^0.9) instead of the forecast's")
    p.add_argument("--noise-correlation", type=float, default=FORECAST_NOISE_CORRELATION,
                   help=f"step-to-step correlation of the runs' noise, 0 ≤ ρ < 1 (default {FORECAST_NOISE_CORRELATION})")
    p.add_argument("--floor", action=argparse.BooleanOptionalAction, default=FORECAST_FLOOR,
                   help="keep the runs above the destination's field pressure altitude within 30 km of it")
    p.add_argument("--envelope", action=argparse.BooleanOptionalAction, default=FORECAST_ENVELOPE,
                   help="fly the runs and the consensus track within an airliner's speed, climb and turn limits "
                        "and above the field near the destination")
    p.add_argument("--approach", action=argparse.BooleanOptionalAction, default=None,
                   help="re-time the runs on the approach to the predicted cluster's speed schedule "
                        "(default: on with --envelope)")
    p.add_argument("--timed-consensus", action=argparse.BooleanOptionalAction, default=True,
                   help="re-time the consensus track towards the runs' median arrival, the more the longer the flight "
                        "left (default on; --no-timed-consensus: the medoid's timing)")
    p.add_argument("--multi-model", action=argparse.BooleanOptionalAction, default=FORECAST_MULTI_MODEL,
                   help="draw the spread from both pipelines' runs pooled (--runs of each; default on with the "
                        "forecast's noise; --no-multi-model: the chosen setting's runs alone)")
    p.add_argument("--runs", type=int, default=20, help="stochastic rollouts (default 20; of each pipeline with "
                   "--multi-model)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default="prediction", help="output prefix (writes PREFIX.geojson/.kml/.csv)")
    p.add_argument("--formats", default="geojson,kml,csv")
    p.add_argument("--plot", action="store_true", help="also write PREFIX.png")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        if args.time is not None:
            if None in (args.lon, args.lat, args.alt_m):
                raise PredictionError("a tactical start (--time) needs --lon, --lat and --alt-m")
            start = StartState(_time_s(args.time), args.lon, args.lat, args.alt_m, args.elapsed_s)
        else:
            start = StartState(_time_s(args.takeoff))
        if args.features is not None:
            try:
                weather = [float(x) for x in args.features.split(",")]
            except ValueError:
                raise WeatherInputError(f"--features {args.features!r}: expected five comma-separated numbers") from None
        else:
            weather = args.metar
        fc = predict_flight(args.data_root, args.route, start, weather, n_runs=args.runs, seed=args.seed,
                            setting=args.setting, device=args.device, estimator=args.estimator,
                            noise_correlation=args.noise_correlation, floor=args.floor,
                            envelope=args.envelope, multi_model=args.multi_model,
                            approach=args.approach,
                            **({} if args.timed_consensus else {"consensus_eta_half_s": None}),
                            **({"sampling_log_std": None} if args.paper_noise else {}))
        from pipeline.config import load_routes, route_by_name
        from pipeline.lake import DataLake

        route = route_by_name(load_routes(DataLake(args.data_root).routes_path), args.route)
        paths = write_outputs(fc, args.out, tuple(f.strip() for f in args.formats.split(",") if f.strip()),
                              plot=args.plot, bbox=route.bbox, destination=route.destination)
    except (PredictionError, WeatherInputError, ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    eta = pd.Timestamp(fc.eta_s["median"], unit="s", tz="UTC")
    spread = fc.eta_s["p90"] - fc.eta_s["p10"]
    print(f"{fc.route} {fc.setting}: cluster {fc.cluster_key} (p = {fc.cluster_probability:.2f}), "
          f"ETA {eta:%Y-%m-%d %H:%M:%S} UTC (10–90 % spread {spread:.0f} s, {fc.eta_s['reached_fraction']:.0%} reached)")
    print(f"  track: {fc.estimator} ({fc.estimator_reason})")
    if fc.track_runs_weight is not None:
        print(f"  timing: the track's arrival weighs the runs' median {fc.track_runs_weight:.2f} and the medoid's "
              f"{1 - fc.track_runs_weight:.2f}")
    how = [f"{fc.runs['run'].nunique()} runs"]
    how += [f"re-timed on the approach to cluster {fc.cluster_key}'s speeds"] if fc.approach else []
    how += [f"arrivals widened ×{fc.time_spread:g} about their median"] if fc.time_spread != 1.0 else []
    how += [f"altitudes widened ×{fc.alt_spread:g} about their median"] if fc.alt_spread != 1.0 else []
    print(f"  spread: {fc.ensemble} ({'; '.join(how)})")
    for note in fc.notes:
        print(f"  note: {note}")
    for kind, path in paths.items():
        print(f"  {kind}: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
