"""The prediction command on a trained lake: a tactical prediction from a test flight's own state follows its cluster."""

import json

import numpy as np
import pandas as pd
import pytest

from pipeline.forecast.spec import PRIOR_SPEC, ForecastSpecError
from pipeline.lake import DataLake
from pipeline.predict.__main__ import main as predict_main
from pipeline.predict.api import StartState, predict_flight
from pipeline.predict.consensus import runs_eta_weight
from pipeline.warehouse import Warehouse

NO_ENVELOPE = dict(envelope=False, approach=False, time_spread=1.0, alt_spread=1.0)
"""The runs as rolled out: without the envelope, neither the approach re-timing nor the spread."""
FEATURES = ["metar_wind_dir_deg", "metar_wind_speed_kt", "metar_altimeter_inhg", "metar_visibility_mi", "metar_gust_kt"]


def _tables(lake: DataLake):
    points = pd.concat(pd.read_parquet(p) for p in sorted((lake.asset_dir("enriched_trajectories")).glob("*.parquet")))
    flights = pd.concat(pd.read_parquet(p) for p in sorted((lake.asset_dir("enriched_flights")).glob("*.parquet")))
    return points, flights.set_index("flight_id")


def _mean_dist_m(track: pd.DataFrame, ref: pd.DataFrame) -> float:
    """Mean distance from each predicted point to the nearest point of a reference track (local metres)."""
    lat0 = np.radians(40.5)
    a = np.c_[track["lon_deg"].to_numpy() * np.cos(lat0), track["lat_deg"].to_numpy()] * 111_195.0
    b = np.c_[ref["lon_deg"].to_numpy() * np.cos(lat0), ref["lat_deg"].to_numpy()] * 111_195.0
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min(axis=1)
    return float(d.mean())


def test_tactical_prediction_follows_the_flights_cluster(trained_lake):
    lake = DataLake(trained_lake.data_root)
    points, flights = _tables(lake)
    clusters = Warehouse(lake).clusters().set_index("flight_id")
    split = Warehouse(lake).split()
    medoids = {c: points[points["flight_id"] == fid] for fid, c in clusters[clusters["is_medoid"]]["cluster_key"].items()}
    tests = split.loc[split["split"] == "test", "flight_id"].tolist()
    assert tests
    # The ci policies are barely trained (a few GAIL iterations on the tiny world; a quarter of their runs reach
    # Madrid), so one seed's median track of 8 runs is a coin with few throws: the claim is checked over three
    # prediction seeds, 75 % of flights × seeds.
    followed, tried = 0, 0
    for fid, seed in ((f, s) for f in tests for s in (3, 4, 5)):
        tried += 1
        track = points[points["flight_id"] == fid].sort_values("step")
        k = len(track) // 2
        state = track.iloc[k]
        start = StartState(time_s=float(state["time_s"]), lon_deg=float(state["lon_deg"]),
                           lat_deg=float(state["lat_deg"]), alt_m=float(state["alt_m"]),
                           elapsed_s=float(state["time_s"] - track["time_s"].iloc[0]))
        features = flights.loc[fid, FEATURES].astype(float).tolist()
        fc = predict_flight(lake.root, "LEBL-LEMD", start, features, n_runs=8, seed=seed)
        true_key = clusters.loc[fid, "cluster_key"]
        assert fc.cluster_key == true_key  # the classifier on the flight's own METAR picks its cluster
        assert 0.5 <= fc.cluster_probability <= 1.0
        own = medoids[true_key][medoids[true_key]["time_s"] - medoids[true_key]["time_s"].iloc[0] >= start.elapsed_s * 0.5]
        other = [m for c, m in medoids.items() if c != true_key]
        d_own = _mean_dist_m(fc.steps, own)
        d_other = min(_mean_dist_m(fc.steps, m) for m in other)
        followed += d_own < d_other
    assert followed >= max(1, int(np.ceil(0.75 * tried))), f"followed its cluster in {followed}/{tried}"


def test_the_cli_says_how_the_consensus_is_timed_and_the_runs_spread(trained_lake, tmp_path, capsys):
    """The command says which forecast spec it used (``--spec``, else the route's calibrated one), how the consensus
    is timed and how the runs are spread; a switch overrides the spec's value."""
    lake = DataLake(trained_lake.data_root)
    prior = tmp_path / "prior.json"
    prior.write_text(PRIOR_SPEC.to_json())
    args = ["--data-root", str(lake.root), "--route", "LEBL-LEMD", "--takeoff", "2016-04-02T10:00Z",
            "--features", "330,8,30.06,6.21,0", "--runs", "4", "--estimator", "Consensus", "--formats", "csv"]
    assert predict_main([*args, "--spec", str(prior), "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert f"forecast spec: prior, chosen on {PRIOR_SPEC.fitted_on}" in out
    assert "timing: the track's arrival weighs the runs' median" in out
    assert "arrivals widened ×1.5 about their median; altitudes widened ×1.3 about their median" in out
    assert predict_main([*args, "--spec", str(prior), "--no-timed-consensus", "--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "timing:" not in out and "forecast spec: prior" in out
    calibrated = Warehouse(lake).forecast_spec_if_any("LEBL-LEMD")
    assert calibrated is not None
    assert predict_main([*args, "--out", str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    assert f"forecast spec: {calibrated.source}, chosen on {calibrated.fitted_on}" in out
    assert ("timing:" in out) == (calibrated.consensus_eta_half_s is not None)
    assert predict_main([*args, "--timed-consensus", "--spec", str(prior), "--no-envelope",
                         "--out", str(tmp_path / "d")]) == 0
    out = capsys.readouterr().out
    assert "timing:" in out and "widened" not in out  # no envelope: no spread either


def test_same_seed_same_output_and_cli_files(trained_lake, tmp_path):
    lake = DataLake(trained_lake.data_root)
    args = ["--data-root", str(lake.root), "--route", "LEBL-LEMD", "--takeoff", "2016-04-02T10:00Z",
            "--metar", "LEMD 021100Z 33008KT 9999 FEW030 15/05 Q1018 NOSIG", "--runs", "6", "--seed", "5", "--plot"]
    assert predict_main([*args, "--out", str(tmp_path / "a")]) == 0
    assert predict_main([*args, "--out", str(tmp_path / "b")]) == 0
    for ext in ("geojson", "kml", "csv"):
        assert (tmp_path / f"a.{ext}").read_bytes() == (tmp_path / f"b.{ext}").read_bytes(), ext
    assert (tmp_path / "a.png").stat().st_size > 10_000
    gj = json.loads((tmp_path / "a.geojson").read_text())
    assert gj["type"] == "FeatureCollection" and gj["features"]
    kinds = {f["geometry"]["type"] for f in gj["features"]}
    assert "LineString" in kinds


def test_prediction_runs_in_the_region_the_policy_was_trained_in(trained_lake, tmp_path):
    """A policy whose metadata says it was trained in the paper's box (margin 0) is rolled out there: no run
    goes on past the box edge (only a run's last point, the one that left, may lie outside)."""
    import shutil

    from pipeline.config import load_routes

    root = tmp_path / "lake"
    shutil.copytree(trained_lake.data_root, root)
    lake = DataLake(root)
    for meta in lake.warehouse.glob("models/cluster_policy/*/policy.json"):
        doc = json.loads(meta.read_text())
        doc["meta"]["box_margin_deg"] = 0.0
        meta.write_text(json.dumps(doc))
    box = load_routes(lake.routes_path)[0].bbox
    # the rollout's own region: the envelope (off here) re-flies the points afterwards, toward the same ones
    fc = predict_flight(root, "LEBL-LEMD", StartState(1459591200.0, 1.0, 41.2, 9000.0, 900.0),
                        [330, 8, 30.06, 6.21, 0], n_runs=12, seed=1,
                        spec=PRIOR_SPEC.replace(multi_model=False, **NO_ENVELOPE))
    assert fc.box_margin_deg == 0.0
    for _, run in fc.runs.groupby("run"):
        inner = run.iloc[:-1]
        assert np.asarray(box.contains(inner["lon_deg"], inner["lat_deg"])).all()


def test_the_forecast_track_is_the_evaluations_best_estimator_or_the_one_asked_for(trained_lake):
    from pipeline.predict.estimators import choose_estimator
    from pipeline.predict.tracks import medoid_continuation

    lake = DataLake(trained_lake.data_root)
    wh = Warehouse(lake)
    start = StartState(1459591200.0, 1.0, 41.2, 9000.0, 900.0)
    features = [330, 8, 30.06, 6.21, 0]
    best = choose_estimator(wh.prediction_metrics(), "MultPolicies", "LEBL-LEMD")
    fc = predict_flight(lake.root, "LEBL-LEMD", start, features, n_runs=6, seed=1)
    assert (fc.estimator, fc.estimator_reason) == (best.estimator, best.reason)
    assert "lowest evaluated 3-D RMSE" in fc.estimator_reason
    assert fc.configuration == "paper"

    medoid = predict_flight(lake.root, "LEBL-LEMD", start, features, n_runs=6, seed=1, estimator="Medoid")
    track = wh.medoid_tracks()[medoid.cluster_key][["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)
    expect = medoid_continuation(track, np.array([1.0, 41.2, 9000.0]))
    got = medoid.steps[["lon_deg", "lat_deg", "alt_m"]].to_numpy()
    np.testing.assert_allclose(got[0], [1.0, 41.2, 9000.0])
    np.testing.assert_allclose(got[1:], expect)
    assert medoid.eta_s["median"] == pytest.approx(start.time_s + 5.0 * len(expect))

    means = [predict_flight(lake.root, "LEBL-LEMD", start, features, n_runs=6, seed=s, estimator="MeanAction")
             for s in (1, 2)]
    assert means[0].estimator == "MeanAction"
    # the mean action does not depend on the sampling seed, the runs (and so the corridor) do
    pd.testing.assert_frame_equal(means[0].steps[["lon_deg", "lat_deg", "alt_m"]],
                                  means[1].steps[["lon_deg", "lat_deg", "alt_m"]])
    assert not means[0].runs.equals(means[1].runs)
    median = predict_flight(lake.root, "LEBL-LEMD", start, features, n_runs=6, seed=1, estimator="MedianTrack")
    assert not np.allclose(median.steps["lon_deg"].to_numpy()[:5], means[0].steps["lon_deg"].to_numpy()[:5])


def test_the_forecast_uses_the_routes_calibrated_spec_or_else_the_prior_and_says_which(trained_lake, tmp_path):
    import shutil

    lake = DataLake(trained_lake.data_root)
    start = StartState(1459591200.0, 1.0, 41.2, 9000.0, 900.0)
    features = [330, 8, 30.06, 6.21, 0]
    kw = dict(n_runs=3, seed=1, estimator="MedianTrack")
    calibrated = Warehouse(lake).forecast_spec_if_any("LEBL-LEMD")
    assert calibrated is not None
    fc = predict_flight(lake.root, "LEBL-LEMD", start, features, **kw)
    assert fc.spec == calibrated and fc.notes[0] == f"the forecast spec {calibrated.source} on {calibrated.fitted_on}"
    asked = predict_flight(lake.root, "LEBL-LEMD", start, features, spec=calibrated, **kw)
    assert asked.spec == calibrated and not any("forecast spec" in n for n in asked.notes)
    pd.testing.assert_frame_equal(asked.runs, fc.runs)
    root = tmp_path / "lake"
    shutil.copytree(trained_lake.data_root, root, ignore=shutil.ignore_patterns("forecast_calibration"))
    prior = predict_flight(root, "LEBL-LEMD", start, features, **kw)
    assert prior.spec == PRIOR_SPEC
    assert "no calibrated forecast spec for LEBL-LEMD" in prior.notes[0] and PRIOR_SPEC.fitted_on in prior.notes[0]
    pd.testing.assert_frame_equal(prior.runs, predict_flight(lake.root, "LEBL-LEMD", start, features,
                                                             spec=PRIOR_SPEC, **kw).runs)


def test_the_ground_floor_and_correlated_noise_reach_the_forecast_runs(trained_lake):
    """With ``ground_floor`` no run goes below the ground floor (the destination's field pressure altitude near it,
    the origin's field elevation near that, sea level elsewhere), already in the rollout (the envelope off) and
    after the envelope; without it these runs go below the field; correlated noise changes the runs."""
    from pipeline.config import load_routes
    from pipeline.forecast.ground import GroundFloor
    from pipeline.geo import haversine_m
    from pipeline.weather.isa import field_pressure_altitude_m

    lake = DataLake(trained_lake.data_root)
    route = load_routes(lake.routes_path)[0]
    dest = route.destination
    start = StartState(1459591200.0, -3.3, 40.6, 1500.0, 2400.0)  # low, ~25 km from Madrid
    features = [330, 8, 30.06, 6.21, 0]
    floor = float(field_pressure_altitude_m(dest.elevation_m, 30.06))
    ground = GroundFloor.for_route(route, PRIOR_SPEC.floor_radius_m)
    kw = dict(n_runs=8, seed=2, estimator="MedianTrack", max_steps=60)
    held = predict_flight(lake.root, "LEBL-LEMD", start, features, spec=PRIOR_SPEC.replace(**NO_ENVELOPE), **kw).runs
    free = predict_flight(lake.root, "LEBL-LEMD", start, features,
                          spec=PRIOR_SPEC.replace(ground_floor=False, **NO_ENVELOPE), **kw).runs
    enveloped = predict_flight(lake.root, "LEBL-LEMD", start, features, spec=PRIOR_SPEC, **kw).runs
    for runs in (held, free, enveloped):
        runs["near"] = haversine_m(runs["lon_deg"], runs["lat_deg"], dest.lon_deg, dest.lat_deg) <= 30_000.0
        runs["floor"] = ground.at(runs["lon_deg"].to_numpy(), runs["lat_deg"].to_numpy(), floor)
    for runs in (held, enveloped):
        after = runs[runs["step"] > 0]
        assert (after["alt_m"] >= after["floor"] - 1e-6).all()
        assert after["near"].any()  # the floor near the destination is exercised
    assert (free.loc[free["near"], "alt_m"] < floor).any()  # without the floor these runs go below the field
    smooth = predict_flight(lake.root, "LEBL-LEMD", start, features, spec=PRIOR_SPEC.replace(noise_correlation=0.9),
                            **kw)
    assert not smooth.runs[["lon_deg", "lat_deg"]].equals(
        predict_flight(lake.root, "LEBL-LEMD", start, features, spec=PRIOR_SPEC, **kw).runs[["lon_deg", "lat_deg"]])


def test_the_consensus_forecast_and_its_runs_fly_within_the_envelope(trained_lake):
    """The consensus track has the medoid's points (its timing), and by default it is re-timed towards the median
    arrival of the runs that arrived (none arrived: it keeps the medoid's and says so); it and the runs pass every
    plausibility check of the evaluation, which the runs without the envelope do not."""
    from pipeline.config import load_routes
    from pipeline.evaluate.config import EvaluationConfig
    from pipeline.evaluate.plausibility import point_violations
    from pipeline.weather.isa import field_pressure_altitude_m

    lake = DataLake(trained_lake.data_root)
    route = load_routes(lake.routes_path)[0]
    start = StartState(1459591200.0, 1.0, 41.2, 9000.0, 900.0)
    features = [330, 8, 30.06, 6.21, 0]
    floor = float(field_pressure_altitude_m(route.destination.elevation_m, 30.06))
    spec = PRIOR_SPEC.replace(sampling_log_std=0.9)
    untimed = spec.replace(consensus_eta_half_s=None)
    kw = dict(n_runs=6, seed=1)
    own = predict_flight(lake.root, "LEBL-LEMD", start, features, estimator="Consensus", spec=untimed, **kw)
    medoid = predict_flight(lake.root, "LEBL-LEMD", start, features, estimator="Medoid", spec=spec, **kw)
    assert own.estimator == "Consensus" and len(own.steps) == len(medoid.steps) and own.track_runs_weight is None
    assert not np.allclose(own.steps["lon_deg"], medoid.steps["lon_deg"])
    fc = predict_flight(lake.root, "LEBL-LEMD", start, features, estimator="Consensus", spec=spec, **kw)
    if fc.eta_s["reached_fraction"] == 0.0:  # no run arrived: nothing to time the track by, and it says so
        assert fc.track_runs_weight is None and len(fc.steps) == len(own.steps)
        assert any("keeps the medoid's timing" in n for n in fc.notes)
    else:
        assert fc.track_runs_weight is not None
    # from take-off some runs arrive: the track's arrival is weighted with the median of theirs alone
    takeoff = StartState(1459591200.0)
    own_t = predict_flight(lake.root, "LEBL-LEMD", takeoff, features, estimator="Consensus", spec=untimed, **kw)
    timed = predict_flight(lake.root, "LEBL-LEMD", takeoff, features, estimator="Consensus", spec=spec, **kw)
    last = timed.runs.groupby("run").agg(steps=("step", "max"), reached=("reached", "first"))
    arrived = last.loc[last["reached"], "steps"]
    assert 0 < len(arrived) < len(last)  # a real mix, so counting the others would give another arrival
    n_own = len(own_t.steps) - 1
    w = runs_eta_weight(n_own * route.dt_s, spec.consensus_eta_half_s)
    assert timed.track_runs_weight == pytest.approx(w) and 0.0 < w < 1.0
    assert len(timed.steps) - 1 == round(w * float(np.median(arrived)) + (1.0 - w) * n_own)
    assert len(timed.steps) - 1 != round(w * float(np.median(last["steps"])) + (1.0 - w) * n_own)
    assert timed.eta_s["median"] == pytest.approx(takeoff.time_s + route.dt_s * (len(timed.steps) - 1))

    def flagged(track: pd.DataFrame) -> int:
        first = (track["step"] == 0).to_numpy()
        v = point_violations(track["lon_deg"], track["lat_deg"], track["alt_m"], track["time_s"], first, route,
                             EvaluationConfig(), floor)
        return int(sum(x.sum() for x in v.values()))

    assert flagged(fc.steps) == 0
    assert flagged(fc.runs.sort_values(["run", "step"])) == 0
    median = predict_flight(lake.root, "LEBL-LEMD", start, features, estimator="MedianTrack", spec=spec, **kw)
    assert median.estimator == "MedianTrack" and flagged(median.steps) == 0
    free = predict_flight(lake.root, "LEBL-LEMD", start, features, estimator="Consensus",
                          spec=spec.replace(**NO_ENVELOPE), **kw)
    assert flagged(free.runs.sort_values(["run", "step"])) > 0


def test_the_forecast_spread_pools_both_pipelines_runs(trained_lake):
    """With ``multi_model`` (the prior's) the runs are the chosen pipeline's then the other pipeline's
    (``MultiModel-Forecast``); the first half are the single-pipeline forecast's runs, and the median track is theirs
    (what ``MultPolicies-Forecast-MedianTrack`` scores); the paper's noise (the policy's own log std) is another
    switch, pooled or not."""
    lake = DataLake(trained_lake.data_root)
    start = StartState(1459591200.0, 1.0, 41.2, 9000.0, 900.0)
    features = [330, 8, 30.06, 6.21, 0]
    kw = dict(n_runs=5, seed=3, estimator="MedianTrack")
    pooled = predict_flight(lake.root, "LEBL-LEMD", start, features, spec=PRIOR_SPEC, **kw)
    single = predict_flight(lake.root, "LEBL-LEMD", start, features, spec=PRIOR_SPEC.replace(multi_model=False), **kw)
    paper = predict_flight(lake.root, "LEBL-LEMD", start, features,
                           spec=PRIOR_SPEC.replace(sampling_log_std=None, multi_model=False), **kw)
    paper_pooled = predict_flight(lake.root, "LEBL-LEMD", start, features,
                                  spec=PRIOR_SPEC.replace(sampling_log_std=None), **kw)
    assert (pooled.ensemble, single.ensemble, paper.ensemble) == ("MultiModel-Forecast", "MultPolicies", "MultPolicies")
    assert paper_pooled.ensemble == "MultiModel-Forecast" and paper_pooled.runs["run"].nunique() == 10
    assert pooled.runs["run"].nunique() == 10 and single.runs["run"].nunique() == paper.runs["run"].nunique() == 5
    assert single.sampling_log_std == PRIOR_SPEC.sampling_log_std and paper.sampling_log_std != single.sampling_log_std
    assert not np.allclose(paper.runs["lon_deg"].to_numpy()[:20], single.runs["lon_deg"].to_numpy()[:20])
    first = pooled.runs[pooled.runs["run"] < 5].reset_index(drop=True)
    pd.testing.assert_frame_equal(first, single.runs.reset_index(drop=True))
    track = ["step", "time_s", "lon_deg", "lat_deg", "alt_m"]
    # the track is the median of the lead pipeline's runs; the corridor is of all the runs
    pd.testing.assert_frame_equal(pooled.steps[track], single.steps[track])
    assert not np.allclose(pooled.steps["alt_p10_m"], single.steps["alt_p10_m"])
    other = pooled.runs[pooled.runs["run"] >= 5]
    # the second half is the other pipeline's policy: not a copy of the first half's runs
    assert not np.allclose(np.sort(other.groupby("run")["lon_deg"].last().to_numpy()),
                           np.sort(first.groupby("run")["lon_deg"].last().to_numpy()))
    one = predict_flight(lake.root, "LEBL-LEMD", start, features, setting="OnePolicy", spec=PRIOR_SPEC, **kw)
    assert one.ensemble == "MultiModel-Forecast" and one.runs["run"].nunique() == 10


def test_the_forecast_runs_are_retimed_only_on_the_approach(trained_lake):
    """With ``approach`` (the prior's) the runs are re-timed to the cluster's approach speeds within the spec's
    approach radius: before a run first comes that near, it is the run without the re-timing; the re-timing needs the
    envelope."""
    from pipeline.config import load_routes
    from pipeline.forecast.spec import APPROACH_MAX_RADIUS_M
    from pipeline.geo import haversine_m

    lake = DataLake(trained_lake.data_root)
    dest = load_routes(lake.routes_path)[0].destination
    start = StartState(1459591200.0, -2.9, 40.7, 3000.0, 2400.0)  # ~60 km from Madrid
    features = [330, 8, 30.06, 6.21, 0]
    # the widest radius the schedules are stored for, so that the barely trained ci policies' runs come within it
    spec = PRIOR_SPEC.replace(multi_model=False, time_spread=1.0, alt_spread=1.0, approach_radius_m=APPROACH_MAX_RADIUS_M)
    kw = dict(n_runs=6, seed=4, estimator="MedianTrack")
    on = predict_flight(lake.root, "LEBL-LEMD", start, features, spec=spec, **kw)
    off = predict_flight(lake.root, "LEBL-LEMD", start, features, spec=spec.replace(approach=False), **kw)
    assert on.approach and not off.approach
    changed = 0
    for run, b in off.runs.groupby("run"):
        a = on.runs[on.runs["run"] == run]
        near = haversine_m(b["lon_deg"], b["lat_deg"], dest.lon_deg, dest.lat_deg) <= spec.approach_radius_m + 5_000.0
        n_far = int(np.argmax(near)) if near.any() else len(b)
        cols = ["lon_deg", "lat_deg", "alt_m"]
        np.testing.assert_allclose(a[cols].to_numpy()[:n_far], b[cols].to_numpy()[:n_far], atol=1e-9)
        changed += int(near.any() and (len(a) != len(b) or not np.allclose(a[cols].to_numpy(), b[cols].to_numpy())))
    assert changed > 0
    with pytest.raises(ForecastSpecError, match="envelope"):
        spec.replace(envelope=False)


def test_the_forecast_runs_arrivals_and_altitudes_spread_about_their_median(trained_lake):
    """With the envelope the runs' numbers of steps and altitudes are widened about their median by the spec's
    ``time_spread`` / ``alt_spread`` (the prior's 1.5 / 1.3); a factor of 2 doubles each run's deviation in steps;
    the factors need the envelope."""
    lake = DataLake(trained_lake.data_root)
    start = StartState(1459591200.0, 1.0, 41.2, 9000.0, 900.0)
    features = [330, 8, 30.06, 6.21, 0]
    spec = PRIOR_SPEC.replace(multi_model=False, sampling_log_std=0.9)
    kw = dict(n_runs=6, seed=5, estimator="MedianTrack")
    flat = predict_flight(lake.root, "LEBL-LEMD", start, features, spec=spec.replace(time_spread=1.0, alt_spread=1.0),
                          **kw)
    wide = predict_flight(lake.root, "LEBL-LEMD", start, features, spec=spec.replace(time_spread=2.0, alt_spread=1.0),
                          **kw)
    default = predict_flight(lake.root, "LEBL-LEMD", start, features, spec=spec, **kw)
    assert (default.time_spread, default.alt_spread) == (PRIOR_SPEC.time_spread, PRIOR_SPEC.alt_spread) == (1.5, 1.3)
    assert (wide.time_spread, wide.alt_spread) == (2.0, 1.0)
    n, m = (f.runs.groupby("run")["step"].max() for f in (flat, wide))
    assert (n != n.median()).any()
    # a run takes max(1, median + 2 × its deviation) steps
    np.testing.assert_allclose(m, np.maximum(1.0, n.median() + 2.0 * (n - n.median())), atol=1.0)
    tall = predict_flight(lake.root, "LEBL-LEMD", start, features, spec=spec.replace(time_spread=1.0, alt_spread=2.0),
                          **kw)
    spread = [f.runs[f.runs["step"] > 0].groupby("step")["alt_m"].std().mean() for f in (flat, tall)]
    assert spread[1] > 1.3 * spread[0]
    with pytest.raises(ForecastSpecError, match="envelope"):
        spec.replace(alt_spread=1.5, envelope=False, approach=False)


def _without_training_flights(src, dst):
    """A copy of the lake whose split has no training flight left in any cluster (so no approach schedule)."""
    import shutil

    shutil.copytree(src, dst)
    wh = Warehouse(DataLake(dst))
    wh.write_split(wh.split().assign(split="test"), wh.split_meta() or {})
    return dst


NO_SCHEDULE_START = StartState(1459591200.0, -2.9, 40.7, 3000.0, 2400.0)


def _no_schedule_spec():
    from pipeline.forecast.spec import APPROACH_MAX_RADIUS_M

    return PRIOR_SPEC.replace(multi_model=False, time_spread=1.0, alt_spread=1.0, approach_radius_m=APPROACH_MAX_RADIUS_M)


def test_without_an_approach_schedule_the_runs_keep_their_timing_and_say_so(trained_lake, tmp_path):
    """A cluster with no training flight gives no approach schedule: a spec with the re-timing keeps the runs' own
    timing there, and the forecast notes why."""
    root = _without_training_flights(trained_lake.data_root, tmp_path / "lake")
    features = [330, 8, 30.06, 6.21, 0]
    spec = _no_schedule_spec()
    kw = dict(n_runs=4, seed=4, estimator="MedianTrack")
    fc = predict_flight(root, "LEBL-LEMD", NO_SCHEDULE_START, features, spec=spec, **kw)
    assert not fc.approach and fc.notes
    assert all("keep their own timing on the approach" in n and fc.cluster_key in n for n in fc.notes)
    own = predict_flight(trained_lake.data_root, "LEBL-LEMD", NO_SCHEDULE_START, features,
                         spec=spec.replace(approach=False), **kw)
    pd.testing.assert_frame_equal(fc.runs, own.runs)
    full = predict_flight(trained_lake.data_root, "LEBL-LEMD", NO_SCHEDULE_START, features, spec=spec, **kw)
    assert full.approach and full.notes == ()
    assert not full.runs.equals(own.runs)  # with the schedule these runs are re-timed


def test_a_missing_approach_schedule_is_noted_once(trained_lake, tmp_path):
    root = _without_training_flights(trained_lake.data_root, tmp_path / "lake")
    fc = predict_flight(root, "LEBL-LEMD", NO_SCHEDULE_START, [330, 8, 30.06, 6.21, 0], n_runs=2, seed=4,
                        estimator="MedianTrack", spec=_no_schedule_spec())
    assert len(fc.notes) == 1, fc.notes
