"""The stopping rule on held-out flights: the score it watches, when it stops, the policy it keeps, resuming,
BC's held-out fit and its per-epoch pair cap."""

import numpy as np
import pytest
import torch

from pipeline.gail.bc import behaviour_clone, epoch_pairs, new_policy
from pipeline.gail.config import GailConfig
from pipeline.gail.stopping import Stopper, StoppingRule
from pipeline.gail.trainer import CHECKPOINT_NAME, train_gail
from pipeline.gail.validation import held_out_score, held_out_starts


class _Killed(Exception):
    pass


def _cfg(**kw):
    return GailConfig.from_preset("ci", n_envs=32, samples_per_iteration=320, checkpoint_every=2,
                                  d_warmup_iterations=1, **kw)


def _split(expert):
    return expert.subset(np.arange(8)), expert.subset(np.arange(8, expert.n_flights))


class _Pol(torch.nn.Module):
    def __init__(self, w):
        super().__init__()
        self.w = torch.nn.Parameter(torch.tensor([float(w)]))


def test_stopper_keeps_the_best_and_stops_after_patience():
    rule = StoppingRule(every=1, patience=2, min_steps=3, min_improvement=0.1)
    st, pol = Stopper(rule), _Pol(0)
    scores = [100.0, 80.0, 75.0, 90.0, 70.0, 69.0, 68.0]  # 75 and 69, 68 are within 10 % of the best: no gain
    stops = []
    for step, s in enumerate(scores):
        pol.w.data.fill_(step)
        stops.append(st.observe(step, {"dtw_mean_m": s, "reached_fraction": 1.0}, pol))
        if stops[-1]:
            break
    # best 100 → 80 (step 1); 75 no; 90 no → patience 2 reached at step 3 (≥ min_steps 3)
    assert stops == [False, False, False, True]
    assert st.best_step == 1 and st.best_score == 80.0 and st.stopped_at == 3
    pol.w.data.fill_(-1)
    st.restore_best(pol)
    assert float(pol.w.detach()) == 1.0
    assert [r["best"] for r in st.curve[:4]] == [True, True, False, False]
    again = Stopper(rule)
    again.load_state_dict(st.state_dict())
    assert again.summary() == st.summary()


def test_min_steps_holds_the_rule_back():
    st = Stopper(StoppingRule(every=1, patience=1, min_steps=5))
    stops = [st.observe(k, {"dtw_mean_m": 10.0}, _Pol(k)) for k in range(7)]
    assert stops == [False, False, False, False, False, True, True]


def test_fixed_rule_scores_nothing():
    rule = StoppingRule.fixed()
    assert not any(rule.due(k) for k in range(10))
    with pytest.raises(ValueError):
        StoppingRule(every=0, patience=1)


def test_the_step_cap_is_scored_when_it_is_not_a_multiple_of_every():
    rule = StoppingRule(every=5, patience=2)
    assert [k for k in range(13) if rule.due(k, 12)] == [0, 5, 10, 12]
    assert [k for k in range(13) if rule.due(k)] == [0, 5, 10]
    assert not StoppingRule.fixed().due(12, 12)


def test_held_out_score_is_the_dtw_rmse_of_mean_action_rollouts(expert, weather, route):
    train, held = _split(expert)
    starts = held_out_starts(held, (0.0, 0.5), max_flights=10)
    assert len(starts) == 2 * held.n_flights and starts.flight_ids == held.flight_ids
    # the start at M = 0.5 is the flight's point round(0.5 (n − 1)); the actual track is what follows it
    n = int(held.lengths[0])
    k = round(0.5 * (n - 1))
    assert starts.start.lon_deg[1] == held.lon_deg[k]
    np.testing.assert_array_equal(starts.actual[1], held.positions(0)[k + 1:])
    cfg = _cfg()
    bc, _ = behaviour_clone(train, GailConfig.from_preset("ci", bc_epochs=30), False, seed=0)
    fresh = new_policy(train, False, cfg, seed=0)
    kw = dict(max_steps=cfg.max_points, box_margin_deg=cfg.box_margin_deg)
    s_bc, s_fresh = held_out_score(bc, starts, weather, route, **kw), held_out_score(fresh, starts, weather, route, **kw)
    assert s_bc["n_starts"] == len(starts) and 0.0 <= s_bc["reached_fraction"] <= 1.0
    assert np.isfinite(s_bc["dtw_mean_m"]) and s_bc["dtw_mean_m"] < s_fresh["dtw_mean_m"]  # training is seen
    # the path mean covers the whole actual future: a prediction that stays at its start is on the path with every
    # actual point, so its score is at least their summed distance from the start over the path's length
    from pipeline.evaluate.metrics import score_predictions
    from pipeline.geo import haversine_m
    stub = [np.repeat(starts.actual[i][:1], 3, axis=0) for i in range(len(starts))]
    t = score_predictions(stub, starts.actual, np.arange(len(starts)), starts.start.time_s, starts.arrival_time_s,
                          route.dt_s)
    for i, a in enumerate(starts.actual):
        d = np.hypot(haversine_m(a[:, 0], a[:, 1], a[0, 0], a[0, 1]), a[:, 2] - a[0, 2])
        assert t["dtw_mean_m"].iloc[i] >= 0.95 * d.sum() / (len(a) + 2)
    assert held_out_score(bc, starts, weather, route, **kw) == s_bc  # deterministic


def test_gail_stops_by_the_rule_and_returns_the_best_policy(expert, weather, route):
    train, held = _split(expert)
    cfg = _cfg()
    pol = new_policy(train, False, cfg, seed=0)
    starts = held_out_starts(held, cfg.eval_fractions, 8)
    # an improvement must be 99 % below the best: none after the start, so the run stops at the first score after
    # min_steps and keeps the policy it started from
    rule = StoppingRule(every=2, patience=1, min_steps=2, min_improvement=0.99)
    res = train_gail(train, weather, route, pol, cfg, seed=3, n_iterations=10, held_out=starts, rule=rule)
    assert len(res.history) == 2 and res.stopping["stopped_at"] == 2 and res.stopping["best_step"] == 0
    assert [r["step"] for r in res.stopping["curve"]] == [0, 2]
    for a, b in zip(res.policy.state_dict().values(), pol.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    # a cap that is not a multiple of ``every``: its last iterations are scored too, so they can be kept
    capped = train_gail(train, weather, route, pol, cfg, seed=3, n_iterations=3, held_out=starts,
                        rule=StoppingRule(every=2, patience=5))
    assert [r["step"] for r in capped.stopping["curve"]] == [0, 2, 3]
    # without held-out flights: the fixed budget, the last policy
    fixed = train_gail(train, weather, route, pol, cfg, seed=3, n_iterations=3)
    assert len(fixed.history) == 3 and fixed.stopping["rule"] == "fixed" and fixed.stopping["curve"] == []


def test_a_resumed_run_stops_where_the_uninterrupted_one_did(tmp_path, expert, weather, route):
    train, held = _split(expert)
    cfg = _cfg()
    pol = new_policy(train, False, cfg, seed=0)
    starts = held_out_starts(held, cfg.eval_fractions, 8)
    rule = StoppingRule(every=1, patience=2, min_steps=0, min_improvement=0.0)
    full = train_gail(train, weather, route, pol, cfg, seed=5, n_iterations=6, held_out=starts, rule=rule)

    def kill_at_3(row):
        if row.get("iteration") == 3 and "phase" not in row:
            raise _Killed

    with pytest.raises(_Killed):
        train_gail(train, weather, route, pol, cfg, seed=5, n_iterations=6, held_out=starts, rule=rule,
                   checkpoint_dir=tmp_path, on_progress=kill_at_3)
    assert (tmp_path / CHECKPOINT_NAME).is_file()
    resumed = train_gail(train, weather, route, pol, cfg, seed=5, n_iterations=6, held_out=starts, rule=rule,
                         checkpoint_dir=tmp_path)
    assert resumed.resumed_from == 2
    assert len(resumed.history) == len(full.history)
    assert [r["step"] for r in resumed.stopping["curve"]] == [r["step"] for r in full.stopping["curve"]]
    assert resumed.stopping["best_step"] == full.stopping["best_step"]
    for (k, a), b in zip(full.policy.state_dict().items(), resumed.policy.state_dict().values(), strict=True):
        np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-5, atol=1e-6, err_msg=k)
    if full.stopping["stopped_at"] is not None:  # a finished run resumed does not train on
        again = train_gail(train, weather, route, pol, cfg, seed=5, n_iterations=6, held_out=starts, rule=rule,
                           checkpoint_dir=tmp_path)
        assert len(again.history) == len(full.history)


def test_bc_held_out_fit_scores_the_calibration_flights_and_keeps_its_best_epoch(expert, weather, route):
    train, held = _split(expert)
    cfg = GailConfig.from_preset("ci", bc_epochs=12, bc_eval_every=3, bc_eval_patience=2)
    rows = []
    pol, rep = behaviour_clone(train, cfg, False, seed=1, on_progress=rows.append, held_out=held, weather=weather,
                               route=route)
    assert rep.validation == "held_out" and rep.fold_val_mse_n == ()
    steps = [r["step"] for r in rep.stopping["curve"]]
    assert steps[0] == 0 and all(s % 3 == 0 for s in steps) and steps[-1] <= 12
    assert rep.epochs == rep.stopping["best_step"]
    best = min(r["dtw_mean_m"] for r in rep.stopping["curve"] if r["best"])
    assert rep.stopping["best_score_m"] == best and rep.stopping["score"] == "dtw_mean_m"
    assert [r["epoch"] for r in rows] == steps
    # the kept policy scores what the curve says
    starts = held_out_starts(held, cfg.eval_fractions, cfg.eval_max_flights, 1)
    again = held_out_score(pol, starts, weather, route, max_steps=cfg.max_points, box_margin_deg=cfg.box_margin_deg)
    assert again["dtw_mean_m"] == pytest.approx(best, rel=1e-6)
    # an epoch cap that is not a multiple of ``bc_eval_every`` is scored too
    capped_cfg = GailConfig.from_preset("ci", bc_epochs=4, bc_eval_every=3, bc_eval_patience=10)
    _, capped = behaviour_clone(train, capped_cfg, False, seed=1, held_out=held, weather=weather, route=route)
    assert [r["step"] for r in capped.stopping["curve"]] == [0, 3, 4]
    # too few held-out flights: the fixed budget with its CV
    _, fixed = behaviour_clone(train, cfg, False, seed=1, held_out=held.subset(np.arange(2)), weather=weather,
                               route=route)
    assert fixed.validation == "cv" and len(fixed.fold_val_mse_n) == cfg.bc_folds


def test_epoch_pairs_take_whole_flights_up_to_the_cap(expert):
    pair_flight = expert.flight_of_point()[expert.pair_points()]
    rng = np.random.default_rng(0)
    assert epoch_pairs(pair_flight, 0, rng) is None
    assert epoch_pairs(pair_flight, len(pair_flight), rng) is None
    cap = len(pair_flight) // 3
    rows = epoch_pairs(pair_flight, cap, rng)
    flights = np.unique(pair_flight[rows])
    assert len(rows) >= cap and len(rows) < cap + np.bincount(pair_flight).max()
    assert len(rows) == sum(int((pair_flight == f).sum()) for f in flights)  # whole flights only
    later = [tuple(np.unique(pair_flight[epoch_pairs(pair_flight, cap, rng)])) for _ in range(5)]
    assert len(set(later) | {tuple(flights)}) > 1  # drawn afresh each epoch
