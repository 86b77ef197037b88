"""The averaged policy (``GailConfig.policy_average``): an exponential moving average of TRPO's iterates, which
training does not see, is what a run keeps, scores and resumes."""

import pytest
import torch

from pipeline.gail.averaging import PolicyAverage
from pipeline.gail.bc import new_policy
from pipeline.gail.config import GailConfig
from pipeline.gail.trainer import CHECKPOINT_NAME, train_gail
from pipeline.gail.validation import held_out_score, held_out_starts


class _Killed(Exception):
    pass


def _cfg(**kw):
    return GailConfig.from_preset("ci", n_envs=32, samples_per_iteration=320, checkpoint_every=2,
                                  d_warmup_iterations=1, stopping="fixed", **kw)


def _state(policy):
    return {k: v.clone() for k, v in policy.state_dict().items()}


def test_the_kept_policy_is_the_moving_average_of_the_iterates_training_does_not_see(expert, weather, route):
    a = 0.6
    start = new_policy(expert, False, _cfg(), seed=0)
    iterates = [_state(start)] + [_state(train_gail(expert, weather, route, start, _cfg(), seed=4,
                                                    n_iterations=n).policy) for n in (1, 2, 3)]
    assert any(not torch.equal(iterates[3][k], iterates[2][k]) for k in iterates[3])  # the policy moved
    averaged = train_gail(expert, weather, route, start, _cfg(policy_average=a), seed=4, n_iterations=3)
    for k, got in averaged.policy.state_dict().items():
        want = iterates[0][k].clone()
        for it in iterates[1:]:
            want = a * want + (1 - a) * it[k]
        torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-7, msg=k)
    # the iterates, and so the discriminator that rewards them, are those of the run without the average
    plain = train_gail(expert, weather, route, start, _cfg(), seed=4, n_iterations=3)
    for k, v in plain.discriminator.state_dict().items():
        assert torch.equal(v, averaged.discriminator.state_dict()[k]), k


def test_the_held_out_rule_scores_and_keeps_the_average(expert, weather, route):
    cfg = _cfg(policy_average=0.5)
    start = new_policy(expert, False, cfg, seed=0)
    held = held_out_starts(expert.subset(list(range(4))), (0.0,), 4, 0)
    rule = GailConfig.from_preset("ci", eval_patience=100, eval_min_iterations=0).gail_rule()
    seen = []
    res = train_gail(expert, weather, route, start, cfg, seed=4, n_iterations=3, held_out=held, rule=rule,
                     on_score=lambda it, pol, s: seen.append((it, _state(pol), s)))
    best = res.stopping["best_step"]
    # every score reached the caller with the policy it scored
    assert [it for it, _, _ in seen] == [c["step"] for c in res.stopping["curve"]] == [0, 1, 2, 3]
    assert [s["dtw_mean_m"] for _, _, s in seen] == [c["dtw_mean_m"] for c in res.stopping["curve"]]
    for k, v in {it: st for it, st, _ in seen}[best].items():
        assert torch.equal(v, res.policy.state_dict()[k]), k
    assert best > 0
    fixed = train_gail(expert, weather, route, start, cfg, seed=4, n_iterations=best)
    # the policy kept is the average as it was at the best-scored iteration
    for k, v in res.policy.state_dict().items():
        torch.testing.assert_close(v, fixed.policy.state_dict()[k], rtol=1e-6, atol=1e-7, msg=k)
    # and the score the rule recorded there is the average's, not the iterate's
    iterate = train_gail(expert, weather, route, start, _cfg(), seed=4, n_iterations=best).policy
    kw = dict(max_steps=cfg.max_points, box_margin_deg=cfg.box_margin_deg)
    recorded = next(c for c in res.stopping["curve"] if c["step"] == best)["dtw_mean_m"]
    assert held_out_score(fixed.policy, held, weather, route, **kw)["dtw_mean_m"] == pytest.approx(recorded, rel=1e-9)
    assert held_out_score(iterate, held, weather, route, **kw)["dtw_mean_m"] != pytest.approx(recorded, rel=1e-6)


def test_a_killed_averaged_run_resumes_to_the_same_average(tmp_path, expert, weather, route):
    cfg = _cfg(policy_average=0.7)
    start = new_policy(expert, True, cfg, seed=0)
    full = train_gail(expert, weather, route, start, cfg, seed=5, n_iterations=5)

    def kill_at_3(row):
        if row["iteration"] == 3:
            raise _Killed

    with pytest.raises(_Killed):
        train_gail(expert, weather, route, start, cfg, seed=5, n_iterations=5, checkpoint_dir=tmp_path,
                   on_progress=kill_at_3)
    assert "policy_average" in torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)
    resumed = train_gail(expert, weather, route, start, cfg, seed=5, n_iterations=5, checkpoint_dir=tmp_path)
    assert resumed.resumed_from == 2
    for k, v in full.policy.state_dict().items():
        torch.testing.assert_close(resumed.policy.state_dict()[k], v, rtol=1e-5, atol=1e-6, msg=k)


def test_the_average_is_a_weight_in_the_open_unit_interval(expert):
    with pytest.raises(ValueError, match="policy_average"):
        GailConfig.from_preset("ci", policy_average=1.0)
    with pytest.raises(ValueError, match="decay"):
        PolicyAverage(new_policy(expert, False, _cfg(), seed=0), 0.0)
