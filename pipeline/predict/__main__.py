"""``python -m pipeline.predict``: predict one flight and write GeoJSON / KML / CSV (and a PNG with --plot).

Without GRIB or METAR in the lake the models were trained without them: leave out --metar/--features (a model
that needs METAR says so). The output's ``inputs`` says which inputs the forecast used.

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
from pipeline.predict.settings import MULT_POLICIES, ONE_POLICY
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
    wx = p.add_mutually_exclusive_group(required=False)
    wx.add_argument("--metar", help="destination forecast as a METAR/TAF-like string (needed by models trained with "
                    "METAR; models trained without it do not use it)")
    wx.add_argument("--features", help="five numbers: wind_dir_deg,wind_speed_kt,altimeter_inhg,visibility_mi,gust_kt")
    p.add_argument("--setting", choices=(MULT_POLICIES, ONE_POLICY), default=MULT_POLICIES)
    p.add_argument("--estimator", choices=ESTIMATORS, default=None,
                   help="the single track to hand out (default: the one the evaluation scored best)")
    p.add_argument("--spec", help="a forecast spec JSON file (pipeline.forecast.spec.ForecastSpec; default: the "
                   "route's calibrated spec from the warehouse, or the prior where there is none)")
    p.add_argument("--paper-noise", action="store_true",
                   help="sample the runs with the policy's own log std (the paper's e^0.9) instead of the spec's")
    p.add_argument("--noise-correlation", type=float, default=None,
                   help="step-to-step correlation of the runs' noise, 0 ≤ ρ < 1 (default: the spec's)")
    p.add_argument("--envelope", action=argparse.BooleanOptionalAction, default=None,
                   help="fly the runs and the track within an airliner's speed, climb and turn limits (default: the "
                        "spec's; --no-envelope also switches off the approach re-timing and the spread)")
    p.add_argument("--approach", action=argparse.BooleanOptionalAction, default=None,
                   help="re-time the runs on the approach to the predicted cluster's speed schedule (default: the "
                        "spec's)")
    p.add_argument("--timed-consensus", action=argparse.BooleanOptionalAction, default=None,
                   help="re-time the consensus track towards the runs' median arrival (default: the spec's; "
                        "--no-timed-consensus: the medoid's timing)")
    p.add_argument("--multi-model", action=argparse.BooleanOptionalAction, default=None,
                   help="draw the spread from both pipelines' runs pooled (--runs of each; default: the spec's; "
                        "--no-multi-model: the chosen setting's runs alone)")
    p.add_argument("--runs", type=int, default=20, help="stochastic rollouts (default 20; of each pipeline with "
                   "--multi-model)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default="prediction", help="output prefix (writes PREFIX.geojson/.kml/.csv)")
    p.add_argument("--formats", default="geojson,kml,csv")
    p.add_argument("--plot", action="store_true", help="also write PREFIX.png")
    return p.parse_args(argv)


def _spec(args: argparse.Namespace):
    """The spec the command's switches ask for: ``--spec`` or the route's (calibrated or prior), with the switches
    applied; None when no switch is given (``predict_flight`` then loads the route's and says which)."""
    from pipeline.forecast.spec import ForecastSpec
    from pipeline.lake import DataLake
    from pipeline.predict.api import route_spec
    from pipeline.warehouse import Warehouse

    changes = {}
    if args.paper_noise:
        changes["sampling_log_std"] = None
    if args.noise_correlation is not None:
        changes["noise_correlation"] = args.noise_correlation
    if args.envelope is False:
        changes.update(envelope=False, approach=False, time_spread=1.0, alt_spread=1.0)
    elif args.envelope:
        changes["envelope"] = True
    if args.approach is not None:
        changes["approach"] = args.approach
    if args.timed_consensus is False:
        changes["consensus_eta_half_s"] = None
    if args.multi_model is not None:
        changes["multi_model"] = args.multi_model
    if args.spec is None and not changes:
        return None
    if args.spec is not None:
        try:
            with open(args.spec) as f:
                base = ForecastSpec.from_json(f.read(), args.spec)
        except OSError as exc:
            raise PredictionError(f"--spec {args.spec}: {exc}") from None
    else:
        base, _ = route_spec(Warehouse(DataLake(args.data_root)), args.route)
    return base.replace(**changes)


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
        spec = _spec(args)
        fc = predict_flight(args.data_root, args.route, start, weather, n_runs=args.runs, seed=args.seed,
                            setting=args.setting, device=args.device, estimator=args.estimator, spec=spec)
        from pipeline.config import load_routes, route_by_name
        from pipeline.lake import DataLake

        route = route_by_name(load_routes(DataLake(args.data_root).routes_path), args.route)
        paths = write_outputs(fc, args.out, tuple(f.strip() for f in args.formats.split(",") if f.strip()),
                              plot=args.plot, bbox=route.bbox, destination=route.destination)
    except (PredictionError, WeatherInputError, ConfigError, ValueError) as exc:  # ForecastSpecError included
        print(f"error: {exc}", file=sys.stderr)
        return 2
    eta = pd.Timestamp(fc.eta_s["median"], unit="s", tz="UTC")
    spread = fc.eta_s["p90"] - fc.eta_s["p10"]
    print(f"{fc.route} {fc.setting}: cluster {fc.cluster_key} (p = {fc.cluster_probability:.2f}), "
          f"ETA {eta:%Y-%m-%d %H:%M:%S} UTC (10–90 % spread {spread:.0f} s, {fc.eta_s['reached_fraction']:.0%} reached)")
    print(f"  track: {fc.estimator} ({fc.estimator_reason})")
    if fc.inputs:
        print(f"  inputs: {fc.inputs}")
    if fc.spec is not None:
        print(f"  forecast spec: {fc.spec.source}, chosen on {fc.spec.fitted_on}")
    if fc.track_runs_weight is not None:
        print(f"  timing: the track's arrival weighs the runs' median {fc.track_runs_weight:.2f} and the medoid's "
              f"{1 - fc.track_runs_weight:.2f}")
    how = [f"{fc.runs['run'].nunique()} runs"]
    how += [f"re-timed on the approach to cluster {fc.cluster_key}'s speeds"] if fc.approach else []
    how += [f"arrivals widened ×{fc.time_spread:g} about their median"] if fc.time_spread != 1.0 else []
    how += [f"altitudes widened ×{fc.alt_spread:g} about their median"] if fc.alt_spread != 1.0 else []
    print(f"  spread: {fc.ensemble} ({'; '.join(how)})")
    for note in fc.notes:
        if not note.startswith("inputs: "):
            print(f"  note: {note}")
    for kind, path in paths.items():
        print(f"  {kind}: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
