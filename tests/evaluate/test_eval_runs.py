"""Prediction runs: batched rollouts of real (behaviour-cloned) policies on the GAIL toy world."""

import copy

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.evaluate.baselines import analogue_library
from pipeline.evaluate.config import (
    ALL_SETTINGS,
    ANALOGUE,
    CONSTANT_VELOCITY,
    MEDOID,
    MULT_POLICIES,
    MULT_POLICIES_MEAN,
    MULT_POLICIES_MEDIAN,
    MULT_POLICIES_TRUE_CLUSTER,
    ONE_POLICY,
    ONE_POLICY_MEAN,
    ONE_POLICY_MEDIAN,
    EvaluationConfig,
)
from pipeline.evaluate.plausibility import ACTUAL_FLIGHTS, actual_plausibility
from pipeline.evaluate.report import build_report
from pipeline.evaluate.rolling import Rolled
from pipeline.evaluate.runs import (
    EvaluationInputError,
    PolicyBank,
    RouteTestSet,
    build_starts,
    run_evaluation,
)
from pipeline.evaluate.scoring import ScoringQueue
from pipeline.evaluate.stage import add_forecast_scores
from pipeline.features import METAR_FEATURES
from pipeline.forecast.spec import PRIOR_SPEC, ForecastSpecError
from pipeline.gail.bc import behaviour_clone, new_policy
from pipeline.gail.config import GailConfig
from pipeline.gail.expert import expert_from_enriched
from pipeline.gail.toyworld import toy_cube, toy_flights, toy_route
from pipeline.gail.weather_torch import TorchWeather
from pipeline.geo import GEOD, east_north_m, haversine_m
from pipeline.predict.approach import SCHEDULE_EDGES_M, cluster_speed_schedule
from pipeline.predict.tracks import median_track

torch.set_num_threads(1)

NO_SPREAD = dict(time_spread=1.0, alt_spread=1.0)
"""The runs as flown: the spread factors need the envelope."""
NO_ENVELOPE = dict(envelope=False, approach=False, **NO_SPREAD)
"""The runs as rolled out: no envelope, and so neither the approach re-timing nor the spread."""


def spec(**changes):
    """The prior forecast spec with ``changes``."""
    return PRIOR_SPEC.replace(**changes)


@pytest.fixture(scope="module")
def world():
    cube = toy_cube()
    flights = toy_flights(cube, 14, np.random.default_rng(11))
    first = flights.groupby("flight_id").first()
    cluster = np.where(first["lat_deg"] > 40.5, "TOY-TOYD-c0", "TOY-TOYD-c1")  # north / south starts
    labels = pd.DataFrame({"flight_id": first.index, "true_cluster": cluster})
    test_ids = list(labels.groupby("true_cluster")["flight_id"].first())  # one test flight per cluster
    train = flights[~flights["flight_id"].isin(test_ids)]
    cfg = GailConfig.from_preset("ci", bc_epochs=15)
    bank = {}
    for key in ("TOY-TOYD-c0", "TOY-TOYD-c1"):
        ids = labels.loc[(labels["true_cluster"] == key) & ~labels["flight_id"].isin(test_ids), "flight_id"]
        bank[key], _ = behaviour_clone(expert_from_enriched(train, ids), cfg, uses_metar=False, seed=1)
    one, _ = behaviour_clone(expert_from_enriched(train), cfg, uses_metar=True, seed=2)
    untrained = new_policy(expert_from_enriched(train), True, cfg, seed=3)
    medoids = {k: train[train["flight_id"] == labels.loc[labels["true_cluster"] == k, "flight_id"].iloc[-1]][
        ["lon_deg", "lat_deg", "alt_m"]].to_numpy() for k in bank}
    info = labels[labels["flight_id"].isin(test_ids)].copy()
    info["predicted_cluster"] = info["true_cluster"].to_numpy()[::-1]  # a classifier that is always wrong
    metar = flights.groupby("flight_id")[list(METAR_FEATURES)].first()
    info = info.join(metar, on="flight_id")
    test = RouteTestSet(toy_route(), flights[flights["flight_id"].isin(test_ids)], info)
    analogues = {"TOY-TOYD": analogue_library(toy_route(), train, 9260.0, 304.8)}
    approach = {k: cluster_speed_schedule(train, set(labels.loc[labels["true_cluster"] == k, "flight_id"]), toy_route(),
                                          SCHEDULE_EDGES_M) for k in bank}  # stored out to 40 km, as the stage does
    return {"weather": TorchWeather(cube), "test": test, "cluster": bank, "one": one, "untrained": untrained,
            "medoids": medoids, "analogues": analogues, "train": train, "approach": approach}


def evaluate(world, seed=0, settings=ALL_SETTINGS, one=None):
    bank = PolicyBank(cluster=world["cluster"], one={"TOY-TOYD": one or world["one"]}, medoids=world["medoids"],
                      approach_speeds=world["approach"],
                      analogues=world["analogues"])
    cfg = EvaluationConfig(n_runs=3, start_fractions=(0.0, 0.5), settings=settings, seed=seed, max_steps=400)
    return run_evaluation([world["test"]], bank, world["weather"], cfg)


def test_runs_layout_start_states_and_scores(world):
    preds, metrics, skipped = evaluate(world)
    assert set(skipped) == {"MultPolicies-BC", "OnePolicy-BC"}
    per = metrics.groupby("setting").size()
    assert per[MULT_POLICIES] == 2 * 2 * 3 and per[MEDOID] == 2 * 2 * 1
    assert per[MULT_POLICIES_MEAN] == per[ONE_POLICY_MEAN] == 2 * 2 * 1  # deterministic: one run per start
    assert per[MULT_POLICIES_MEDIAN] == per[ONE_POLICY_MEDIAN] == 2 * 2 * 1
    assert per[ANALOGUE] == per[CONSTANT_VELOCITY] == 2 * 2 * 1
    assert np.isfinite(metrics["rmse_3d_m"]).all() and (metrics["n_pred_points"] > 0).all()
    # step 0 of every run is the actual state at k = round(M (n - 1))
    traj = world["test"].trajectories
    for (fid, m), g in preds[(preds["setting"] == ONE_POLICY) & (preds["step"] == 0)].groupby(["flight_id", "M"], observed=True):
        f = traj[traj["flight_id"] == fid].sort_values("step")
        k = int(round(m * (len(f) - 1)))
        assert np.allclose(g[["lon_deg", "lat_deg", "alt_m"]].to_numpy(), f[["lon_deg", "lat_deg", "alt_m"]].to_numpy()[k])
    # predictions and metrics agree on the number of points of each run
    n = preds[preds["step"] > 0].groupby(["setting", "flight_id", "M", "run"], observed=True).size()
    m = metrics.set_index(["setting", "flight_id", "M", "run"])["n_pred_points"]
    assert (n.reindex(m.index) == m).all()
    # the true-cluster setting uses the true cluster, MultPolicies the (here always wrong) predicted one
    tc = metrics[metrics["setting"] == MULT_POLICIES_TRUE_CLUSTER]
    assert (tc["cluster_key"] == tc["true_cluster"]).all()
    mp = metrics[metrics["setting"] == MULT_POLICIES]
    assert (mp["cluster_key"] != mp["true_cluster"]).all()


def test_same_seed_same_runs_and_trained_beats_untrained(world):
    _, a, _ = evaluate(world, seed=5, settings=(ONE_POLICY,))
    _, b, _ = evaluate(world, seed=5, settings=(ONE_POLICY,))
    _, c, _ = evaluate(world, seed=6, settings=(ONE_POLICY,))
    pd.testing.assert_frame_equal(a, b)
    assert not np.allclose(a["rmse_3d_m"], c["rmse_3d_m"])
    _, u, _ = evaluate(world, seed=5, settings=(ONE_POLICY,), one=world["untrained"])
    assert a["rmse_3d_m"].mean() < u["rmse_3d_m"].mean()


def test_missing_cluster_policy_is_a_clear_error(world):
    bank = PolicyBank(cluster={"TOY-TOYD-c0": world["cluster"]["TOY-TOYD-c0"]})
    cfg = EvaluationConfig(n_runs=1, settings=(MULT_POLICIES,))
    with pytest.raises(EvaluationInputError, match="TOY-TOYD-c1"):
        run_evaluation([world["test"]], bank, world["weather"], cfg)


def test_mean_action_rollout_is_the_noise_free_policy(world):
    """The mean-action settings follow the policy mean: identical under any rollout seed, equal to the
    stochastic runs' limit of zero noise, and different from the sampled runs of the same policy."""
    _, a, _ = evaluate(world, seed=1, settings=(ONE_POLICY_MEAN, ONE_POLICY))
    _, b, _ = evaluate(world, seed=2, settings=(ONE_POLICY_MEAN,))
    mean_a = a[a["setting"] == ONE_POLICY_MEAN].reset_index(drop=True)
    pd.testing.assert_frame_equal(mean_a, b.reset_index(drop=True))
    one = world["one"]
    quiet = type(one)(one.obs_names, one.hidden, log_std=-30.0)  # the same network with ~zero noise
    quiet.load_state_dict({k: v for k, v in one.state_dict().items() if k != "log_std"}, strict=False)
    _, q, _ = evaluate(world, seed=3, settings=(ONE_POLICY,), one=quiet)
    q0 = q[q["run"] == 0].reset_index(drop=True)
    assert np.allclose(q0["rmse_3d_m"], mean_a["rmse_3d_m"], rtol=1e-5)  # float32 rounding of mean + ~0
    sampled = a[a["setting"] == ONE_POLICY]
    assert not np.allclose(sampled[sampled["run"] == 0]["rmse_3d_m"].to_numpy(), mean_a["rmse_3d_m"].to_numpy())


def test_median_track_holds_arrived_runs_and_stops_at_the_median_length():
    a = np.column_stack([np.arange(4.0), np.zeros(4), np.full(4, 100.0)])       # 4 points, ends at x=3
    b = np.column_stack([np.arange(6.0) * 2, np.ones(6), np.full(6, 300.0)])    # 6 points
    c = np.column_stack([np.arange(5.0) * 3, np.full(5, 2.0), np.full(5, 200.0)])
    med = median_track([a, b, c])
    assert med.shape == (5, 3)                                   # median length of 4, 6, 5
    assert np.allclose(med[:, 1], 1.0) and np.allclose(med[:, 2], 200.0)
    assert np.allclose(med[:, 0], [0, 2, 4, 6, 8])               # x: a held at 3 from step 4 on; median(3, 8, 12) = 8


def test_median_track_setting_scores_the_median_of_the_same_runs(world):
    preds, metrics, _ = evaluate(world, seed=4, settings=(ONE_POLICY, ONE_POLICY_MEDIAN))
    runs = preds[(preds["setting"] == ONE_POLICY) & (preds["step"] > 0)]
    med = preds[(preds["setting"] == ONE_POLICY_MEDIAN) & (preds["step"] > 0)]
    for (fid, m), g in runs.groupby(["flight_id", "M"], observed=True):
        tracks = [r[["lon_deg", "lat_deg", "alt_m"]].to_numpy() for _, r in g.groupby("run")]
        got = med[(med["flight_id"] == fid) & (med["M"] == m)][["lon_deg", "lat_deg", "alt_m"]].to_numpy()
        assert np.allclose(got, median_track(tracks))
    # asking for the median alone rolls the same runs out (same seeds) and gives the same scores
    _, alone, _ = evaluate(world, seed=4, settings=(ONE_POLICY_MEDIAN,))
    both = metrics[metrics["setting"] == ONE_POLICY_MEDIAN].reset_index(drop=True)
    pd.testing.assert_frame_equal(alone.reset_index(drop=True), both)
    # the median of 3 noisy runs is closer to the actual than the average run
    assert both["rmse_3d_m"].mean() < metrics[metrics["setting"] == ONE_POLICY]["rmse_3d_m"].mean()


def test_runs_end_at_the_region_each_policy_was_trained_in(world):
    """Same seeds, same draws: the runs of a policy trained with margin 0 end at the route's box; the same
    weights recorded as trained with a 0.5° margin run on (the same points first)."""

    def runs(margin):
        policy = copy.deepcopy(world["untrained"])  # wanders: many runs leave the box
        policy.meta = {"box_margin_deg": margin}
        bank = PolicyBank(one={"TOY-TOYD": policy})
        cfg = EvaluationConfig(n_runs=3, start_fractions=(0.0, 0.5), settings=(ONE_POLICY,), seed=7, max_steps=300)
        return run_evaluation([world["test"]], bank, world["weather"], cfg)

    p0, m0, _ = runs(0.0)
    p1, m1, _ = runs(0.5)
    assert (m1["n_pred_points"].to_numpy() >= m0["n_pred_points"].to_numpy()).all()
    assert (m1["n_pred_points"].to_numpy() > m0["n_pred_points"].to_numpy()).any()
    box = world["test"].route.bbox
    last0 = p0.groupby(["flight_id", "M", "run"], observed=True).tail(1)
    cut = last0[~np.asarray(box.contains(last0["lon_deg"], last0["lat_deg"]))]
    assert len(cut) > 0
    key = ["flight_id", "M", "run", "step"]
    same = p0.merge(p1, on=key, suffixes=("_0", "_1"))
    assert len(same) == len(p0) and np.allclose(same["lon_deg_0"], same["lon_deg_1"])


def test_scoring_in_a_worker_process_gives_the_same_results(world):
    bank = PolicyBank(cluster=world["cluster"], one={"TOY-TOYD": world["one"]}, medoids=world["medoids"],
                      approach_speeds=world["approach"])
    out = []
    for workers in (0, 2):  # two workers: each setting's runs are scored in two chunks
        cfg = EvaluationConfig(n_runs=2, start_fractions=(0.0, 0.5), seed=3, max_steps=300, scoring_workers=workers,
                               settings=(MULT_POLICIES, ONE_POLICY_MEDIAN, MEDOID))
        out.append(run_evaluation([world["test"]], bank, world["weather"], cfg))
    pd.testing.assert_frame_equal(out[0][1], out[1][1])
    pd.testing.assert_frame_equal(out[0][0], out[1][0])
    with pytest.raises(ValueError, match="scoring_workers"):
        EvaluationConfig(scoring_workers=-1)


@pytest.mark.parametrize("workers", [0, 2])
def test_true_cluster_reuses_multpolicies_runs_where_the_classifier_is_right(world, workers):
    """Where the predicted cluster is the true one, MultPolicies-TrueCluster's runs are MultPolicies' own
    (common random numbers); elsewhere they are the true cluster policy's runs, the same as when the
    setting is evaluated alone."""
    test = world["test"]
    flights = test.flights.copy()
    right = flights["flight_id"].iloc[0]
    at = flights["flight_id"] == right
    flights.loc[at, "predicted_cluster"] = flights.loc[at, "true_cluster"]
    partly_right = RouteTestSet(test.route, test.trajectories, flights)
    bank = PolicyBank(cluster=world["cluster"])

    def run(settings):
        cfg = EvaluationConfig(n_runs=3, start_fractions=(0.0, 0.5), settings=settings, max_steps=400,
                               scoring_workers=workers)
        preds, metrics, _ = run_evaluation([partly_right], bank, world["weather"], cfg)
        return preds, metrics

    preds, metrics = run((MULT_POLICIES, MULT_POLICIES_TRUE_CLUSTER))
    alone_preds, alone = run((MULT_POLICIES_TRUE_CLUSTER,))
    cols = [c for c in metrics.columns if c != "setting"]
    keys = ["flight_id", "M", "run"]

    def rows(frame, setting, fid):
        return frame[(frame["setting"] == setting) & (frame["flight_id"] == fid)][cols].sort_values(keys).reset_index(drop=True)

    wrong = flights.loc[~at, "flight_id"].iloc[0]
    pd.testing.assert_frame_equal(rows(metrics, MULT_POLICIES_TRUE_CLUSTER, right), rows(metrics, MULT_POLICIES, right))
    pd.testing.assert_frame_equal(rows(metrics, MULT_POLICIES_TRUE_CLUSTER, wrong),
                                  rows(alone, MULT_POLICIES_TRUE_CLUSTER, wrong))
    assert not np.allclose(rows(metrics, MULT_POLICIES_TRUE_CLUSTER, wrong)["rmse_3d_m"],
                           rows(metrics, MULT_POLICIES, wrong)["rmse_3d_m"])
    tc = metrics[metrics["setting"] == MULT_POLICIES_TRUE_CLUSTER]
    assert (tc["cluster_key"] == tc["true_cluster"]).all() and len(tc) == 2 * 2 * 3
    pcols = ["flight_id", "M", "run", "step", "lon_deg", "lat_deg", "alt_m"]
    p = preds[preds["setting"] == MULT_POLICIES_TRUE_CLUSTER][pcols].reset_index(drop=True)
    pa = alone_preds[alone_preds["setting"] == MULT_POLICIES_TRUE_CLUSTER][pcols].reset_index(drop=True)
    w = p["flight_id"] == wrong
    pd.testing.assert_frame_equal(p[w].reset_index(drop=True), pa[pa["flight_id"] == wrong].reset_index(drop=True))


def test_dropping_finished_runs_gives_the_same_evaluation(world):
    """``rollout_compact_below`` is a speed knob only: the scores with and without it agree."""
    bank = PolicyBank(cluster=world["cluster"], one={"TOY-TOYD": world["one"]})
    out = {}
    for c in (0.0, 0.75):
        cfg = EvaluationConfig(n_runs=3, start_fractions=(0.0, 0.5), settings=(MULT_POLICIES, ONE_POLICY),
                               max_steps=400, scoring_workers=0, rollout_compact_below=c)
        out[c] = run_evaluation([world["test"]], bank, world["weather"], cfg)[1]
    # float32 matrix products over fewer rows round differently in the last bits; counts and outcomes are exact
    pd.testing.assert_frame_equal(out[0.0], out[0.75], rtol=1e-5, atol=0.01)  # metres, seconds
    with pytest.raises(ValueError, match="rollout_compact_below"):
        EvaluationConfig(rollout_compact_below=2.0)


def test_baselines_and_forecast_scores_on_the_toy_world(world):
    """Analogue and ConstantVelocity go through the same runs and scoring as every setting; every setting gets
    probabilistic scores per start and plausibility counts per run, and the report shows them."""
    settings = (ONE_POLICY, ONE_POLICY_MEDIAN, MEDOID, ANALOGUE, CONSTANT_VELOCITY)
    preds, metrics, _ = evaluate(world, seed=2, settings=settings)
    test = world["test"]
    starts = build_starts(test, (0.0, 0.5))
    lib = world["analogues"]["TOY-TOYD"]
    for _, row in starts.table.iterrows():
        got = preds[(preds["setting"] == ANALOGUE) & (preds["flight_id"] == row["flight_id"])
                    & np.isclose(preds["M"], row["M"])].sort_values("step")[["lon_deg", "lat_deg", "alt_m"]].to_numpy()
        start = row[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float)
        track, fid = lib.forecast(start, row["elapsed_s"])
        assert fid in set(world["train"]["flight_id"]) and np.allclose(got, np.vstack([start, track]))
    cv = preds[preds["setting"] == CONSTANT_VELOCITY]
    first = cv[cv["step"] <= 1].groupby(["flight_id", "M"], observed=True)
    for (fid, m), g in first:  # the first step keeps the start's ground speed
        row = starts.table[(starts.table["flight_id"] == fid) & np.isclose(starts.table["M"], m)].iloc[0]
        p = g.sort_values("step")[["lon_deg", "lat_deg"]].to_numpy()
        assert GEOD.inv(p[0, 0], p[0, 1], p[1, 0], p[1, 1])[2] == pytest.approx(row["gs_mps"] * 5.0, rel=1e-6)
    metrics, ensemble = add_forecast_scores(preds, metrics, [test], EvaluationConfig(start_fractions=(0.0, 0.5)))
    assert len(ensemble) == len(settings) * len(starts.table)
    stochastic = ensemble[ensemble["setting"] == ONE_POLICY]
    assert stochastic["lateral_cover_80"].between(0, 1).all() and (stochastic["corridor_width_m"] > 0).all()
    single = ensemble[ensemble["setting"] != ONE_POLICY]
    assert single["lateral_cover_80"].isna().all() and (single["energy_score_m"] > 0).all()
    # for one run the energy score is the mean time-aligned 3-D distance to the actual points
    med = ensemble[(ensemble["setting"] == MEDOID)].iloc[0]
    i = starts.table.index[(starts.table["flight_id"] == med["flight_id"]) & np.isclose(starts.table["M"], med["M"])][0]
    track = preds[(preds["setting"] == MEDOID) & (preds["flight_id"] == med["flight_id"]) & np.isclose(preds["M"], med["M"])
                  & (preds["step"] > 0)].sort_values("step")[["lon_deg", "lat_deg", "alt_m"]].to_numpy()
    future = starts.future[i]
    held = np.vstack([track, np.repeat(track[-1:], max(0, len(future) - len(track)), axis=0)])[:len(future)]
    e, n = east_north_m(held[:, 0], held[:, 1], future[:, 0], future[:, 1])
    assert med["energy_score_m"] == pytest.approx(np.sqrt(e**2 + n**2 + (held[:, 2] - future[:, 2]) ** 2).mean(), rel=1e-9)
    assert {"n_below_floor", "n_overspeed", "n_vertical_rate", "n_turn_rate"} <= set(metrics.columns)
    reference = actual_plausibility([test], EvaluationConfig(start_fractions=(0.0, 0.5)))
    assert (reference["setting"] == ACTUAL_FLIGHTS).all() and len(reference) == len(starts.table)
    assert reference["n_pred_points"].tolist() == [len(f) for f in starts.future]
    rep = build_report(metrics, ensemble=ensemble, plausibility_reference=reference)
    assert ACTUAL_FLIGHTS in set(rep.plausibility["setting"])
    assert "calibration.png" in rep.images and "## Probabilistic scores" in rep.markdown
    assert "## Physical plausibility" in rep.markdown and set(rep.plausibility["setting"]) == {*settings, ACTUAL_FLIGHTS}
    assert set(rep.probabilistic.reset_index()["setting"]) == set(settings)
    assert {ANALOGUE, CONSTANT_VELOCITY} <= set(rep.summary["setting"])


def test_a_setting_that_reuses_runs_cannot_be_scored_before_its_base(world):
    test = world["test"]
    starts = build_starts(test, (0.0,))
    n = len(starts.table)
    reuse = Rolled(MULT_POLICIES_TRUE_CLUSTER, np.full(n, "k"), [f[:3] for f in starts.future], np.ones(n, bool), 1,
                   shared_from=MULT_POLICIES, shared=np.ones(n, bool))
    with ScoringQueue(EvaluationConfig(scoring_workers=0)) as queue, pytest.raises(EvaluationInputError,
                                                                                   match="submit MultPolicies first"):
        queue.submit(test, starts, reuse)


def test_forecast_settings_sample_with_the_forecast_noise_and_leave_the_policy_alone(world):
    """``…-Forecast`` rolls the same policy with the spec's ``sampling_log_std``: at ~zero noise its runs are the mean
    action, the policy's own log std is untouched, and its median track is scored as one prediction per start."""
    from pipeline.evaluate.config import ONE_POLICY_FORECAST, ONE_POLICY_FORECAST_MEDIAN

    one = world["one"]
    own = one.log_std.clone()
    bank = PolicyBank(one={"TOY-TOYD": one}, cluster=world["cluster"])  # the prior's multi_model rolls out both
    base = dict(n_runs=3, start_fractions=(0.0, 0.5), seed=4, max_steps=400)
    noise_alone = dict(near_log_std=None, **NO_ENVELOPE)
    quiet = EvaluationConfig(settings=(ONE_POLICY_FORECAST, ONE_POLICY_MEAN, ONE_POLICY_FORECAST_MEDIAN),
                             forecast=spec(sampling_log_std=-30.0, **noise_alone), **base)
    _, m, _ = run_evaluation([world["test"]], bank, world["weather"], quiet)
    assert torch.equal(one.log_std, own)
    fc = m[m["setting"] == ONE_POLICY_FORECAST]
    mean = m[m["setting"] == ONE_POLICY_MEAN].set_index(["flight_id", "M"])["rmse_3d_m"]
    for _, g in fc.groupby("run"):
        np.testing.assert_allclose(g.set_index(["flight_id", "M"])["rmse_3d_m"].reindex(mean.index), mean, rtol=1e-5)
    assert (m.groupby("setting").size()[ONE_POLICY_FORECAST_MEDIAN]) == 2 * 2
    # the first step's spread about the common start is the sampling noise itself: e^(0.3 − 0.9) ≈ 0.55 as wide
    wide = EvaluationConfig(settings=(ONE_POLICY, ONE_POLICY_FORECAST), forecast=spec(sampling_log_std=0.3, **noise_alone),
                            **dict(base, n_runs=40, max_steps=3))
    p, _, _ = run_evaluation([world["test"]], bank, world["weather"], wide)
    first = p[p["step"] == 1]
    spread = first.groupby(["setting", "flight_id", "M"], observed=True)["lat_deg"].std().groupby("setting", observed=True).mean()
    ratio = spread[ONE_POLICY_FORECAST] / spread[ONE_POLICY]
    assert ratio == pytest.approx(np.exp(wide.forecast.sampling_log_std - float(one.log_std)), rel=0.25), ratio


def test_consensus_combines_its_members_and_the_forecast_flies_within_the_envelope(world):
    """``Consensus`` is one track per start with the medoid's points (its timing); with the envelope it and the
    forecast's runs pass every plausibility check, which the unconstrained runs do not; with the medoid as its
    only member and no envelope it is the medoid."""
    from pipeline.evaluate.config import CONSENSUS, MULT_POLICIES_FORECAST, MULT_POLICIES_FORECAST_MEDIAN
    from pipeline.evaluate.plausibility import VIOLATIONS, flight_floors_m, plausibility_counts

    bank = PolicyBank(cluster=world["cluster"], one={"TOY-TOYD": world["one"]}, medoids=world["medoids"],
                      approach_speeds=world["approach"])
    test = world["test"]
    base = dict(n_runs=4, start_fractions=(0.0, 0.5), seed=2, max_steps=400)
    cfg = EvaluationConfig(settings=(CONSENSUS, MULT_POLICIES_FORECAST, MULT_POLICIES_FORECAST_MEDIAN, MEDOID),
                           forecast=spec(sampling_log_std=0.9, consensus_eta_half_s=None), **base)
    p, m, _ = run_evaluation([test], bank, world["weather"], cfg)
    per = m.groupby("setting").size()
    assert per[CONSENSUS] == 2 * 2 and set(m["setting"]) == {CONSENSUS, MULT_POLICIES_FORECAST,
                                                               MULT_POLICIES_FORECAST_MEDIAN, MEDOID}
    n = m.set_index(["setting", "flight_id", "M"])["n_pred_points"]
    assert (n[CONSENSUS] == n[MEDOID]).all()
    counts = plausibility_counts(p, {test.route.name: test.route}, cfg, flight_floors_m([test]))
    flagged = counts.groupby("setting", observed=True)[list(VIOLATIONS)].sum().sum(axis=1)
    assert flagged[CONSENSUS] == 0 and flagged[MULT_POLICIES_FORECAST] == 0 and flagged[MULT_POLICIES_FORECAST_MEDIAN] == 0
    free = EvaluationConfig(settings=(MULT_POLICIES_FORECAST,), forecast=spec(sampling_log_std=0.9, **NO_ENVELOPE),
                            **base)
    p_free, _, _ = run_evaluation([test], bank, world["weather"], free)
    assert plausibility_counts(p_free, {test.route.name: test.route}, free)[list(VIOLATIONS)].to_numpy().sum() > 0
    only = EvaluationConfig(settings=(MEDOID, CONSENSUS), forecast=spec(
        sampling_log_std=0.9, consensus_weights=((MEDOID, 1.0),), consensus_eta_half_s=None, **NO_ENVELOPE), **base)
    p1, _, _ = run_evaluation([test], PolicyBank(medoids=world["medoids"], cluster=world["cluster"],
                                                 one={"TOY-TOYD": world["one"]}), world["weather"], only)
    keys = ["flight_id", "M", "step"]
    a = p1[p1["setting"] == CONSENSUS].sort_values(keys)[["lon_deg", "lat_deg", "alt_m"]].to_numpy()
    b = p1[p1["setting"] == MEDOID].sort_values(keys)[["lon_deg", "lat_deg", "alt_m"]].to_numpy()
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_the_consensus_is_retimed_towards_the_forecast_runs_arrival(world):
    """With ``consensus_eta_half_s`` the consensus keeps its path and arrives at the weighted mean of its own arrival
    and the median one of the ``MultiModel-Forecast`` runs that arrived (the runs weigh all with a tiny τ½, nothing
    with a huge one; a start none of whose runs arrived keeps its own), within the envelope; the runs it is timed by
    are the setting's own, rolled out once."""
    from pipeline.evaluate.config import CONSENSUS, MULTI_MODEL_FORECAST
    from pipeline.evaluate.plausibility import VIOLATIONS, flight_floors_m, plausibility_counts
    from pipeline.predict.consensus import timed_consensus

    bank = PolicyBank(cluster=world["cluster"], one={"TOY-TOYD": world["one"]}, medoids=world["medoids"],
                      approach_speeds=world["approach"])
    test = world["test"]
    base = dict(n_runs=4, start_fractions=(0.0, 0.5), seed=2, max_steps=400)
    keys = ["setting", "flight_id", "M"]

    def evaluated(half, **changes):
        cfg = EvaluationConfig(settings=(CONSENSUS, MULTI_MODEL_FORECAST, MEDOID),
                               forecast=spec(sampling_log_std=0.9, consensus_eta_half_s=half, **changes), **base)
        p, m, _ = run_evaluation([test], bank, world["weather"], cfg)
        return cfg, p, m

    def arrived_steps(m):
        """Per start, the steps of the forecast runs that reached the destination (the ones that time it)."""
        r = m[(m["setting"] == MULTI_MODEL_FORECAST) & m["reached"].astype(bool)]
        return {k: g["n_pred_points"].to_numpy() for k, g in r.groupby(["flight_id", "M"], observed=True)}

    _, p_own, m_own = evaluated(None)
    cfg, p_all, m_all = evaluated(1e-3)
    n_own, n_all = (m.set_index(keys)["n_pred_points"] for m in (m_own, m_all))
    assert (n_own[CONSENSUS] == n_own[MEDOID]).all()
    arrived = arrived_steps(m_all)
    assert arrived  # some start has an arrived run, so the re-timing is exercised
    for (fid, m), n in n_all[CONSENSUS].items():
        want = np.median(arrived[(fid, m)]) if (fid, m) in arrived else n_own[(CONSENSUS, fid, m)]
        assert abs(n - want) <= 0.5, (fid, m, n, want)
    assert (n_all[CONSENSUS] != n_own[CONSENSUS]).any()
    counts = plausibility_counts(p_all, {test.route.name: test.route}, cfg, flight_floors_m([test]))
    assert counts.groupby("setting", observed=True)[list(VIOLATIONS)].sum().loc[CONSENSUS].sum() == 0
    _, p_none, _ = evaluated(1e12)
    order = ["flight_id", "M", "step"]
    a = p_none[p_none["setting"] == CONSENSUS].sort_values(order)[["lon_deg", "lat_deg", "alt_m"]].to_numpy()
    b = p_own[p_own["setting"] == CONSENSUS].sort_values(order)[["lon_deg", "lat_deg", "alt_m"]].to_numpy()
    np.testing.assert_array_equal(a, b)
    # without the envelope, the timed track is the own one re-timed by the arrived runs' lengths, flight by flight
    _, p_free_own, _ = evaluated(None, **NO_ENVELOPE)
    _, p_free, m_free = evaluated(600.0, **NO_ENVELOPE)
    arrived = arrived_steps(m_free)
    starts = build_starts(test, base["start_fractions"]).table
    for (fid, m), g in p_free[p_free["setting"] == CONSENSUS].groupby(["flight_id", "M"], observed=True):
        own = p_free_own[(p_free_own["setting"] == CONSENSUS) & (p_free_own["flight_id"] == fid) & (p_free_own["M"] == m)]
        own_xyz = own.sort_values("step")[["lon_deg", "lat_deg", "alt_m"]].to_numpy()[1:]
        row = starts[(starts["flight_id"] == fid) & np.isclose(starts["M"], m)].iloc[0]
        want = (timed_consensus(row[["lon_deg", "lat_deg", "alt_m"]].to_numpy(dtype=float), own_xyz,
                                arrived[(fid, m)], 600.0, test.route.dt_s) if (fid, m) in arrived else own_xyz)
        np.testing.assert_allclose(g.sort_values("step")[["lon_deg", "lat_deg", "alt_m"]].to_numpy()[1:], want,
                                   atol=1e-9)


def _forecast_inputs(world, bank, starts, config):
    """The forecaster's models and start states of the toy world's test flights, as the evaluation makes them."""
    from pipeline.evaluate.rolling import forecast_models, start_seeds
    from pipeline.forecast.forecaster import ForecastStarts

    test = world["test"]
    return (forecast_models(bank, test.route.name),
            ForecastStarts.from_table(starts.table, start_seeds(test, starts, config)))


def test_the_consensus_timing_needs_the_forecast_runs(world):
    """A consensus re-timed towards the runs' arrival cannot be made without the runs; the evaluation rolls them out
    for it even when no runs setting is asked for."""
    from pipeline.evaluate.config import CONSENSUS
    from pipeline.evaluate.rolling import roll_setting
    from pipeline.forecast.forecaster import ForecastError, forecast_starts

    with pytest.raises(ForecastSpecError, match="consensus_eta_half_s"):
        spec(consensus_eta_half_s=0.0)
    with pytest.raises(ValueError, match="consensus_eta_half_s"):  # a ValueError, named where it is read
        EvaluationConfig(forecast={"consensus_eta_half_s": -1.0})
    test = world["test"]
    bank = PolicyBank(cluster=world["cluster"], one={"TOY-TOYD": world["one"]}, medoids=world["medoids"])
    starts = build_starts(test, (0.0,))
    cfg = EvaluationConfig(n_runs=2, start_fractions=(0.0,), max_steps=300,
                           forecast=spec(consensus_weights=((MEDOID, 1.0),), **NO_ENVELOPE))
    models, fs = _forecast_inputs(world, bank, starts, cfg)
    with pytest.raises(ForecastError, match="consensus's re-timing needs the runs"):
        forecast_starts(cfg.forecast, models, test.route, fs, world["weather"], cfg.n_runs, consensus=True,
                        roll=False, max_steps=cfg.max_steps)
    untimed = forecast_starts(cfg.forecast.replace(consensus_eta_half_s=None), models, test.route, fs,
                              world["weather"], cfg.n_runs, consensus=True, roll=False, max_steps=cfg.max_steps)
    assert untimed.runs == {} and len(untimed.consensus) == len(fs)
    alone = roll_setting(CONSENSUS, test, starts, bank, world["weather"], cfg)
    assert len(alone.tracks) == len(fs) and alone.n_runs == 1


def test_consensus_weights_are_checked():
    from pipeline.evaluate.config import MULT_POLICIES_FORECAST

    for weights in (((MULT_POLICIES_MEAN, 1.0),),  # no medoid to align onto
                    ((MEDOID, 0.5), (ONE_POLICY_MEAN, 0.4)),  # not summing to 1
                    ((MEDOID, 0.5), (MULT_POLICIES_FORECAST, 0.5)),  # not a single track
                    ((MEDOID, 1.2), (ONE_POLICY_MEAN, -0.2)),  # a negative weight
                    ((MEDOID, 0.5), (MEDOID, 0.5))):  # the same track twice
        with pytest.raises(ForecastSpecError, match="consensus_weights"):
            spec(consensus_weights=weights)
    with pytest.raises(ValueError, match="EvaluationConfig.forecast: ForecastSpec.consensus_weights"):
        EvaluationConfig(forecast={"consensus_weights": [[MULT_POLICIES_MEAN, 1.0]]})
    ok = EvaluationConfig(forecast={"consensus_weights": [[MEDOID, 0.6], [ONE_POLICY_MEAN, 0.4]]})
    assert ok.forecast.consensus_weights == ((MEDOID, 0.6), (ONE_POLICY_MEAN, 0.4))


def test_the_forecast_noise_near_the_destination_has_its_own_log_std(world):
    """``near_log_std`` replaces the runs' noise within ``near_radius_m`` of the destination: near zero everywhere (a
    radius wider than the world) the runs are the mean action; a radius no run comes within changes nothing (a
    radius must be positive)."""
    from pipeline.evaluate.config import ONE_POLICY_FORECAST

    bank = PolicyBank(one={"TOY-TOYD": world["one"]}, cluster=world["cluster"])
    base = dict(n_runs=3, start_fractions=(0.0, 0.5), seed=4, max_steps=400)
    noise = dict(sampling_log_std=0.3, **NO_ENVELOPE)
    quiet = EvaluationConfig(settings=(ONE_POLICY_FORECAST, ONE_POLICY_MEAN),
                             forecast=spec(near_log_std=-30.0, near_radius_m=1e8, **noise), **base)
    _, m, _ = run_evaluation([world["test"]], bank, world["weather"], quiet)
    mean = m[m["setting"] == ONE_POLICY_MEAN].set_index(["flight_id", "M"])["rmse_3d_m"]
    for _, g in m[m["setting"] == ONE_POLICY_FORECAST].groupby("run"):
        np.testing.assert_allclose(g.set_index(["flight_id", "M"])["rmse_3d_m"].reindex(mean.index), mean, rtol=1e-5)
    plain, _, _ = run_evaluation([world["test"]], bank, world["weather"], EvaluationConfig(
        settings=(ONE_POLICY_FORECAST,), forecast=spec(near_log_std=None, **noise), **base))
    nowhere, _, _ = run_evaluation([world["test"]], bank, world["weather"], EvaluationConfig(
        settings=(ONE_POLICY_FORECAST,), forecast=spec(near_log_std=-30.0, near_radius_m=1.0, **noise), **base))
    dest = world["test"].route.destination
    assert haversine_m(plain["lon_deg"], plain["lat_deg"], dest.lon_deg, dest.lat_deg).min() > 1.0
    pd.testing.assert_frame_equal(plain, nowhere)
    with pytest.raises(ForecastSpecError, match="near_radius_m"):
        spec(near_radius_m=0.0)


def test_the_multi_model_forecast_pools_both_forecast_settings_runs(world):
    """``MultiModel-Forecast`` holds, per start, ``MultPolicies-Forecast``'s runs then ``OnePolicy-Forecast``'s, the
    same tracks and scores whether or not the members were asked for; asked for alone it rolls them out itself;
    without one of the pipelines' models it is an error naming it."""
    from pipeline.evaluate.config import MULT_POLICIES_FORECAST, MULTI_MODEL_FORECAST, ONE_POLICY_FORECAST
    from pipeline.evaluate.ensemble import ensemble_scores
    from pipeline.evaluate.rolling import roll_setting

    bank = PolicyBank(cluster=world["cluster"], one={"TOY-TOYD": world["one"]}, approach_speeds=world["approach"])
    test = world["test"]
    base = dict(n_runs=3, start_fractions=(0.0, 0.5), seed=5, max_steps=300)
    members = (MULT_POLICIES_FORECAST, ONE_POLICY_FORECAST)
    cfg = EvaluationConfig(settings=(*members, MULTI_MODEL_FORECAST), **base)
    p, m, _ = run_evaluation([test], bank, world["weather"], cfg)
    n_starts = len(build_starts(test, cfg.start_fractions).table)
    assert m.groupby("setting").size().to_dict() == {MULT_POLICIES_FORECAST: 3 * n_starts,
                                                     ONE_POLICY_FORECAST: 3 * n_starts, MULTI_MODEL_FORECAST: 6 * n_starts}
    keys = ["flight_id", "M", "step"]
    pooled = p[p["setting"] == MULTI_MODEL_FORECAST]
    for k, s in enumerate(members):
        own = p[p["setting"] == s].sort_values(["flight_id", "M", "run", "step"])
        part = pooled[pooled["run"].between(3 * k, 3 * k + 2)].sort_values(["flight_id", "M", "run", "step"])
        np.testing.assert_array_equal(part[["lon_deg", "lat_deg", "alt_m"]].to_numpy(),
                                      own[["lon_deg", "lat_deg", "alt_m"]].to_numpy())
    mm = m[m["setting"] == MULTI_MODEL_FORECAST].sort_values(["flight_id", "M", "run"])["rmse_3d_m"].to_numpy()
    parts = [m[m["setting"] == s].sort_values(["flight_id", "M", "run"]) for s in members]
    both = pd.concat([parts[0], parts[1].assign(run=parts[1]["run"] + 3)]).sort_values(["flight_id", "M", "run"])
    np.testing.assert_allclose(mm, both["rmse_3d_m"].to_numpy())
    alone, _, _ = run_evaluation([test], bank, world["weather"], EvaluationConfig(settings=(MULTI_MODEL_FORECAST,), **base))
    pd.testing.assert_frame_equal(alone.sort_values(["run", *keys]).reset_index(drop=True)[["lon_deg", "lat_deg"]],
                                  pooled.sort_values(["run", *keys]).reset_index(drop=True)[["lon_deg", "lat_deg"]])
    # pooling two ensembles widens the corridor at least as much as the narrower member's
    e = ensemble_scores(p, [test], cfg).groupby("setting")["corridor_width_m"].mean()
    assert e[MULTI_MODEL_FORECAST] >= min(e[MULT_POLICIES_FORECAST], e[ONE_POLICY_FORECAST])
    starts = build_starts(test, (0.0,))
    with pytest.raises(EvaluationInputError, match="no OnePolicy policy"):
        roll_setting(MULTI_MODEL_FORECAST, test, starts, PolicyBank(cluster=world["cluster"]), world["weather"], cfg)
    with pytest.raises(EvaluationInputError, match="no MultPolicies policy"):
        roll_setting(MULTI_MODEL_FORECAST, test, starts, PolicyBank(one={"TOY-TOYD": world["one"]}), world["weather"],
                     cfg)


def test_a_pipelines_forecast_settings_need_only_that_pipelines_models(world):
    """A pipeline's forecast runs, median track and mean-action track do not need the other pipeline's model: with
    only one pipeline in the bank they are scored (``available_settings`` keeps them), the same runs as with both."""
    from pipeline.evaluate.config import MULT_POLICIES_FORECAST, MULT_POLICIES_FORECAST_MEDIAN
    from pipeline.evaluate.rolling import available_settings

    cfg = EvaluationConfig(n_runs=2, start_fractions=(0.0,), seed=1, max_steps=300,
                           settings=(MULT_POLICIES_FORECAST, MULT_POLICIES_FORECAST_MEDIAN, MULT_POLICIES_MEAN))
    both = PolicyBank(cluster=world["cluster"], one={"TOY-TOYD": world["one"]}, approach_speeds=world["approach"])
    alone = PolicyBank(cluster=world["cluster"], approach_speeds=world["approach"])
    assert available_settings(alone, cfg.settings) == (list(cfg.settings), {})
    p_both, _, _ = run_evaluation([world["test"]], both, world["weather"], cfg)
    p_alone, _, _ = run_evaluation([world["test"]], alone, world["weather"], cfg)
    pd.testing.assert_frame_equal(p_alone, p_both)


def test_pooled_runs_hold_each_starts_runs_of_every_member_in_order():
    from pipeline.forecast.forecaster import Runs, pooled_runs

    def runs(name, n_start, n_runs, offset, reached):
        tracks = [np.full((2 + r, 3), offset + 10.0 * i + r) for i in range(n_start) for r in range(n_runs)]
        return Runs(name, tracks, np.full(n_start * n_runs, reached), n_runs)

    lead, other = runs("a", 3, 2, 0.0, True), runs("b", 3, 4, 100.0, False)
    pooled = pooled_runs([lead, other])
    assert pooled.n_runs == 6 and len(pooled.tracks) == 3 * 6 and pooled.reached.shape == (18,)
    for i in range(3):
        tracks, reached = pooled.of(i)
        want = lead.of(i)[0] + other.of(i)[0]
        assert all(a is b for a, b in zip(tracks, want, strict=True))
        assert reached.tolist() == [True] * 2 + [False] * 4


def test_the_forecast_runs_spread_about_their_median_in_time_and_altitude(world):
    """``time_spread`` widens each start's runs' numbers of steps about their median by its factor, and
    ``alt_spread`` their altitudes about the per-step median (``pipeline.predict.spread``), within the envelope: no
    plausibility violation."""
    from pipeline.evaluate.config import MULT_POLICIES_FORECAST
    from pipeline.evaluate.plausibility import VIOLATIONS, flight_floors_m, plausibility_counts

    bank = PolicyBank(cluster=world["cluster"], one={"TOY-TOYD": world["one"]}, approach_speeds=world["approach"])
    test = world["test"]
    base = dict(n_runs=6, start_fractions=(0.0, 0.5), seed=3, max_steps=400, settings=(MULT_POLICIES_FORECAST,))

    def evaluated(t, a):
        cfg = EvaluationConfig(forecast=spec(sampling_log_std=0.9, time_spread=t, alt_spread=a), **base)
        p, _, _ = run_evaluation([test], bank, world["weather"], cfg)
        counts = plausibility_counts(p, {test.route.name: test.route}, cfg, flight_floors_m([test]))
        assert counts[list(VIOLATIONS)].to_numpy().sum() == 0
        return p

    def steps(p):
        return p.groupby(["flight_id", "M", "run"], observed=True)["step"].max()

    p1, p_t, p_a = evaluated(1.0, 1.0), evaluated(2.0, 1.0), evaluated(1.0, 2.0)
    n1, nt = steps(p1), steps(p_t)
    med1 = n1.groupby(level=["flight_id", "M"], observed=True).transform("median")
    dev1 = n1 - med1
    assert (dev1 != 0).any()
    # a run takes max(1, m + 2 (n − m)) steps: twice its deviation, but at least one step
    np.testing.assert_allclose(nt, np.maximum(1.0, med1 + 2.0 * dev1), atol=1.0)
    assert (steps(p_a) == n1).all()

    def alt_spread(p):
        return p[p["step"] > 0].groupby(["flight_id", "M", "step"], observed=True)["alt_m"].std().mean()

    assert 1.4 < alt_spread(p_a) / alt_spread(p1) <= 2.0 + 1e-6
    with pytest.raises(ForecastSpecError, match="need envelope=True"):
        spec(alt_spread=1.5, envelope=False, approach=False)
    with pytest.raises(ForecastSpecError, match="must be > 0"):
        spec(time_spread=0.0)


def test_the_forecast_runs_are_retimed_on_the_approach_only(world):
    """With ``approach`` the forecast's runs are the same until they first come within the spec's approach radius of
    the destination, and there they are their predicted cluster's schedule's re-timing (``result_on_approach`` of
    the enveloped runs); without a schedule for the cluster the runs keep their timing and the forecast says so;
    the re-timing needs the envelope."""
    from pipeline.evaluate.config import MULT_POLICIES_FORECAST
    from pipeline.evaluate.rolling import forecast_for

    bank = PolicyBank(cluster=world["cluster"], one={"TOY-TOYD": world["one"]}, approach_speeds=world["approach"])
    test = world["test"]
    dest = test.route.destination
    base = dict(n_runs=3, start_fractions=(0.0, 0.5), seed=6, max_steps=400, settings=(MULT_POLICIES_FORECAST,))
    on_cfg = EvaluationConfig(forecast=spec(**NO_SPREAD), **base)
    off_cfg = EvaluationConfig(forecast=spec(approach=False, **NO_SPREAD), **base)
    p_on, _, _ = run_evaluation([test], bank, world["weather"], on_cfg)
    p_off, _, _ = run_evaluation([test], bank, world["weather"], off_cfg)
    changed = 0
    for (fid, m, run), on in p_on.groupby(["flight_id", "M", "run"], observed=True):
        off = p_off[(p_off["flight_id"] == fid) & (p_off["M"] == m) & (p_off["run"] == run)].sort_values("step")
        a, b = (t[["lon_deg", "lat_deg", "alt_m"]].to_numpy() for t in (on.sort_values("step"), off))
        near = haversine_m(b[:, 0], b[:, 1], dest.lon_deg, dest.lat_deg) <= on_cfg.forecast.approach_radius_m + 2_000.0
        n_far = int(np.argmax(near)) if near.any() else len(b)
        np.testing.assert_allclose(a[:n_far], b[:n_far], atol=1e-9)
        changed += int(near.any() and (len(a) != len(b) or not np.allclose(a, b)))
    assert changed > 0
    # no schedule for the clusters: the runs keep their own timing, and the forecast notes each cluster
    no_schedule = PolicyBank(cluster=world["cluster"], one={"TOY-TOYD": world["one"]})
    p_none, _, _ = run_evaluation([test], no_schedule, world["weather"], on_cfg)
    pd.testing.assert_frame_equal(p_none, p_off)
    starts = build_starts(test, base["start_fractions"])
    fc = forecast_for(base["settings"], test, starts, no_schedule, world["weather"], on_cfg, on_cfg.forecast)
    clusters = sorted(set(starts.table["predicted_cluster"].astype(str)))
    assert len(fc.notes) == len(clusters)
    for key, note in zip(clusters, fc.notes, strict=True):
        assert key in note and "no approach speed schedule" in note and "keep their own timing" in note
    with pytest.raises(ForecastSpecError, match="approach: needs envelope=True"):
        spec(envelope=False)


def test_the_report_notes_clusters_without_approach_speeds_in_a_band(world):
    """A note per cluster whose schedule lacks a band of its route's spec; the schedules are stored out to 40 km and
    a band beyond the spec's approach radius is not re-timed, so its gap is not noted."""
    from pipeline.evaluate.stage import approach_notes

    test = world["test"]
    route = test.route.name
    key = str(test.flights["predicted_cluster"].iat[0])
    n = int((test.flights["predicted_cluster"].astype(str) == key).sum())
    assert approach_notes(world["approach"], [test]) == []
    full = {k: np.where(np.isfinite(v), v, 70.0) for k, v in world["approach"].items()}  # every band
    assert len(full[key]) == len(SCHEDULE_EDGES_M) - 1
    assert approach_notes(full, [test]) == []
    gappy = {k: v.copy() for k, v in full.items()}
    gappy[key][0] = np.nan
    notes = approach_notes(gappy, [test])
    assert len(notes) == 1 and key in notes[0] and "0–5 km" in notes[0] and f"its {n} test flights" in notes[0]
    far = {k: v.copy() for k, v in full.items()}
    far[key][5] = np.nan  # 25–30 km: beyond the prior's 20 km
    assert approach_notes(far, [test]) == []
    wide = approach_notes(far, [test], {route: spec(approach_radius_m=30_000.0)})
    assert len(wide) == 1 and "25–30 km" in wide[0]
    assert approach_notes(gappy, [test], {route: spec(approach=False)}) == []  # no re-timing, nothing to note
    assert approach_notes(gappy, [test], default=spec(approach=False)) == []


def test_the_consensus_is_timed_by_the_runs_that_arrived_and_the_report_counts_the_rest(world):
    """Only the forecast runs that reached the destination time the consensus (a run that left the region or hit
    the point cap says nothing of the arrival); a start with none keeps the medoid's timing, and the report counts
    those starts."""
    import dataclasses

    from pipeline.evaluate.config import CONSENSUS, MULTI_MODEL_FORECAST
    from pipeline.evaluate.rolling import roll_setting
    from pipeline.evaluate.stage import consensus_timing_notes
    from pipeline.forecast.forecaster import _consensus, forecast_starts
    from pipeline.predict.consensus import timed_consensus

    bank = PolicyBank(cluster=world["cluster"], one={"TOY-TOYD": world["one"]}, medoids=world["medoids"],
                      approach_speeds=world["approach"])
    test = world["test"]
    starts = build_starts(test, (0.0, 0.5))
    cfg = EvaluationConfig(forecast=spec(consensus_weights=((MEDOID, 1.0),), consensus_eta_half_s=600.0,
                                         **NO_ENVELOPE),
                           n_runs=4, start_fractions=(0.0, 0.5), seed=2, max_steps=400)
    medoid = roll_setting(MEDOID, test, starts, bank, world["weather"], cfg)
    models, fs = _forecast_inputs(world, bank, starts, cfg)
    fc = forecast_starts(cfg.forecast, models, test.route, fs, world["weather"], cfg.n_runs, consensus=True,
                         max_steps=cfg.max_steps)
    runs = fc.pooled
    k, xyz = runs.n_runs, fs.xyz
    for a, b in zip(fc.medoid, medoid.tracks, strict=True):
        np.testing.assert_array_equal(a, b)
    for i, track in enumerate(fc.consensus):  # the forecast's own consensus: timed by its arrived runs
        arrived = [len(t) for t, ok in zip(*runs.of(i), strict=True) if ok]
        want = timed_consensus(xyz[i], medoid.tracks[i], arrived, 600.0, test.route.dt_s) if arrived else medoid.tracks[i]
        np.testing.assert_allclose(track, want)
        assert np.isnan(fc.consensus_runs_weight[i]) == (not arrived)
    # the longest run of every start did not arrive: the median is the others'
    reached = np.ones(len(runs.tracks), dtype=bool)
    for i in range(len(xyz)):
        lengths = [len(t) for t in runs.tracks[i * k:(i + 1) * k]]
        reached[i * k + int(np.argmax(lengths))] = False
    partly, weight = _consensus(cfg.forecast, fc.medoid, {}, dataclasses.replace(runs, reached=reached), fs,
                                test.route, None, fs.destination_floor_m(test.route))
    assert np.isfinite(weight).all()
    for i, track in enumerate(partly):
        arrived = [len(t) for t, ok in zip(runs.tracks[i * k:(i + 1) * k], reached[i * k:(i + 1) * k], strict=True)
                   if ok]
        np.testing.assert_allclose(track, timed_consensus(xyz[i], medoid.tracks[i], arrived, 600.0, test.route.dt_s))
    none, weight = _consensus(cfg.forecast, fc.medoid, {}, dataclasses.replace(runs, reached=np.zeros_like(reached)),
                              fs, test.route, None, fs.destination_floor_m(test.route))
    assert np.isnan(weight).all()
    for a, b in zip(none, medoid.tracks, strict=True):
        np.testing.assert_array_equal(a, b)
    # the report's count, from the per-run metrics
    full = EvaluationConfig(settings=(CONSENSUS, MULTI_MODEL_FORECAST), n_runs=3, start_fractions=(0.0, 0.5), seed=2,
                            max_steps=400)
    _, metrics, _ = run_evaluation([test], bank, world["weather"], full)
    mm = metrics[metrics["setting"] == MULTI_MODEL_FORECAST]
    per_start = mm.groupby(["flight_id", "M"], observed=True)["reached"].any()
    assert per_start.any()  # some start has an arrived run, so the test below has one to take away
    fid, m = next(k for k, ok in per_start.items() if ok)
    lost = metrics.copy()
    lost.loc[(lost["setting"] == MULTI_MODEL_FORECAST) & (lost["flight_id"] == fid) & (lost["M"] == m), "reached"] = False
    notes = consensus_timing_notes(lost, full)
    assert len(notes) == 1 and f"at {int((~per_start).sum()) + 1} of {len(per_start)} starts" in notes[0]
    untimed = spec(consensus_eta_half_s=None)
    assert consensus_timing_notes(lost, dataclasses.replace(full, forecast=untimed)) == []
    assert consensus_timing_notes(lost, full, {test.route.name: untimed}) == []  # the route's own spec decides
    assert len(consensus_timing_notes(lost, dataclasses.replace(full, forecast=untimed), {test.route.name: PRIOR_SPEC})) == 1
    everywhere = lost.assign(reached=True)
    assert consensus_timing_notes(everywhere, full) == []
