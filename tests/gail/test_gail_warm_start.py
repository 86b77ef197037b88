"""Warm starts of a retraining (``pipeline.gail.warm``): which saved policy a new month starts from, and the
warehouse's history of replaced policies that makes a rerun start from the same one."""

import numpy as np
import pytest
import torch

from pipeline.gail.bc import behaviour_clone, new_policy
from pipeline.gail.config import GailConfig
from pipeline.gail.policy_io import save_policy
from pipeline.gail.warm import choose_warm_start
from pipeline.lake import DataLake
from pipeline.warehouse import CLUSTER_POLICY, Warehouse


def _save(d, expert, months, seed, uses_metar=False):
    pol = new_policy(expert, uses_metar, GailConfig.from_preset("ci"), seed=seed)
    save_policy(pol, d, {"months": list(months), "iterations": 3, "seed": seed})
    return pol


def test_the_largest_strict_subset_of_the_months_is_chosen(tmp_path, expert):
    a = _save(tmp_path / "a", expert, ["2016-04"], 1)
    _save(tmp_path / "b", expert, ["2016-04", "2016-05"], 2)
    _save(tmp_path / "c", expert, ["2016-04", "2016-05", "2016-06"], 3)  # the months read now: not a start
    names = expert.obs_names(False)
    w = choose_warm_start([tmp_path / x for x in "abc"], ("2016-04", "2016-05", "2016-06"), names)
    assert w.warm and w.record["from"] == "previous_policy" and w.record["months"] == ["2016-04", "2016-05"]
    assert w.record["dir"] == "b" and w.record["seed"] == 2
    w = choose_warm_start([tmp_path / x for x in "abc"], ("2016-04", "2016-05"), names)
    for x, y in zip(w.policy.state_dict().values(), a.state_dict().values(), strict=True):
        assert torch.equal(x, y)
    # nothing trained on fewer months: from scratch, and why
    w = choose_warm_start([tmp_path / "a"], ("2016-04",), names)
    assert not w.warm and w.record["from"] == "scratch" and "strict subset" in w.record["why"]


def test_a_policy_with_other_inputs_is_not_a_start(tmp_path, expert):
    _save(tmp_path / "m", expert, ["2016-04"], 1, uses_metar=True)
    w = choose_warm_start([tmp_path / "m"], ("2016-04", "2016-05"), expert.obs_names(False))
    assert not w.warm and "differ" in w.record["skipped"][0]


def test_replaced_policies_are_kept_by_their_months(tmp_path, expert):
    wh = Warehouse(DataLake(tmp_path))
    assert wh.policy_versions(CLUSTER_POLICY, "R-c0") == []
    cfg = GailConfig.from_preset("ci")
    april, _ = behaviour_clone(expert, cfg, False, seed=0)
    wh.save_policy(CLUSTER_POLICY, "R-c0", april, {"months": ["2016-04"]})
    assert wh.archive_policy(CLUSTER_POLICY, "R-c0", ["2016-04"]) is None  # same months: a rerun replaces it
    kept = wh.archive_policy(CLUSTER_POLICY, "R-c0", ["2016-04", "2016-05"])
    assert kept.name == "2016-04_2016-04_1"
    may = new_policy(expert, False, cfg, seed=9)
    wh.save_policy(CLUSTER_POLICY, "R-c0", may, {"months": ["2016-04", "2016-05"]})
    versions = wh.policy_versions(CLUSTER_POLICY, "R-c0")
    assert [v.name for v in versions] == ["R-c0", "2016-04_2016-04_1"]
    # rerunning May's retraining starts from April's policy again, though May's replaced it
    w = choose_warm_start(versions, ("2016-04", "2016-05"), expert.obs_names(False))
    assert w.record["months"] == ["2016-04"]
    for x, y in zip(w.policy.state_dict().values(), april.state_dict().values(), strict=True):
        np.testing.assert_array_equal(x.numpy(), y.numpy())


def _learners(expert, seed):
    from pipeline.gail.networks import Discriminator, ValueCritic

    gen = torch.Generator().manual_seed(seed)
    n = len(expert.obs_names(False))
    return Discriminator(n, (8, 8), generator=gen), ValueCritic(n, (8, 8), generator=gen)


def test_a_policy_s_discriminator_and_critic_come_with_it_and_only_with_it(tmp_path, expert):
    wh = Warehouse(DataLake(tmp_path))
    cfg = GailConfig.from_preset("ci")
    april = new_policy(expert, False, cfg, seed=1)
    disc, critic = _learners(expert, 4)
    wh.save_policy(CLUSTER_POLICY, "R-c0", april, {"months": ["2016-04"]}, learners=(disc, critic))
    kept = wh.archive_policy(CLUSTER_POLICY, "R-c0", ["2016-04", "2016-05"])
    assert (kept / "learners.pt").is_file()
    w = choose_warm_start(wh.policy_versions(CLUSTER_POLICY, "R-c0"), ("2016-04", "2016-05"),
                          expert.obs_names(False))
    assert w.record["learners"] is True
    for got, want in ((w.learners["disc"], disc.state_dict()), (w.learners["critic"], critic.state_dict())):
        assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in want)
    # a policy saved without them drops the old file: it never passes for the new policy's
    may = new_policy(expert, False, cfg, seed=2)
    wh.save_policy(CLUSTER_POLICY, "R-c0", may, {"months": ["2016-04", "2016-05"]})
    assert not (wh.policy_dir(CLUSTER_POLICY, "R-c0") / "learners.pt").exists()
    # a learners file beside another policy than it was saved with is refused, and why is recorded
    (kept / "learners.pt").replace(wh.policy_dir(CLUSTER_POLICY, "R-c0") / "learners.pt")
    w = choose_warm_start(wh.policy_versions(CLUSTER_POLICY, "R-c0"), ("2016-04", "2016-05", "2016-06"),
                          expert.obs_names(False))
    assert w.record["months"] == ["2016-04", "2016-05"] and w.learners is None
    assert "another policy" in w.record["learners"]


def test_gail_carries_on_from_the_warm_start_s_discriminator_and_critic(expert, weather, route):
    from pipeline.gail.trainer import train_gail

    cfg = GailConfig.from_preset("ci", n_envs=32, samples_per_iteration=320, d_warmup_iterations=1)
    pol = new_policy(expert, False, cfg, seed=0)
    first = train_gail(expert, weather, route, pol, cfg, seed=3, n_iterations=2)
    learners = {"disc": first.discriminator.state_dict(), "critic": first.critic.state_dict()}
    untouched = train_gail(expert, weather, route, first.policy, cfg, seed=4, n_iterations=0,
                           warm_learners=learners)
    for net, got in (("disc", untouched.discriminator), ("critic", untouched.critic)):
        assert all(torch.equal(t, learners[net][k]) for k, t in got.state_dict().items()), net
    fresh = train_gail(expert, weather, route, first.policy, cfg, seed=4, n_iterations=1)
    warm = train_gail(expert, weather, route, first.policy, cfg, seed=4, n_iterations=1, warm_learners=learners)
    # the same policy and seed, so the same first batch: its rewards and the critic's fit differ by D and the critic
    for k in ("reward/mean", "disc/loss", "critic/loss"):
        assert warm.history[0][k] != fresh.history[0][k], k
    again = train_gail(expert, weather, route, first.policy, cfg, seed=4, n_iterations=1, warm_learners=learners)
    assert again.history[0]["reward/mean"] == warm.history[0]["reward/mean"]
    # D has learnt already, so no warm-up: the policy steps in the first iteration, as it does not from scratch
    assert warm.history[0]["policy/kl"] > 0.0 and fresh.history[0]["policy/kl"] == 0.0
    assert any(not torch.equal(a, b) for a, b in zip(warm.policy.state_dict().values(),
                                                     first.policy.state_dict().values(), strict=True))


def test_a_warm_start_trains_within_its_own_trust_region(expert, cube, route):
    from pipeline.gail.data import TrainingData
    from pipeline.gail.train import train_gail_policy

    cfg = GailConfig.from_preset("ci", n_envs=32, samples_per_iteration=320, d_warmup_iterations=0, n_iterations=3,
                                 max_kl=0.01, warm_max_kl=1e-5)
    data = TrainingData(expert, cube, route, ("2016-04",))
    pol = new_policy(expert, False, cfg, seed=0)
    cold = train_gail_policy(data, pol, cfg, seed=1)
    warm = train_gail_policy(data, pol, cfg, seed=1, warm=True)
    assert max(r["policy/kl"] for r in cold.history) > 1e-5
    assert all(r["policy/kl"] <= 1e-5 * (1 + 1e-6) for r in warm.history)
    with pytest.raises(ValueError, match="warm_max_kl"):
        GailConfig.from_preset("ci", warm_max_kl=0.0)


def test_the_gail_asset_takes_the_learners_of_the_policy_its_bc_started_from(tmp_path, expert):
    import dagster as dg

    from assets.training import _warm_learners

    wh = Warehouse(DataLake(tmp_path))
    cfg = GailConfig.from_preset("ci")
    disc, critic = _learners(expert, 4)
    wh.save_policy(CLUSTER_POLICY, "R-c0", new_policy(expert, False, cfg, seed=1), {"months": ["2016-04"]},
                   learners=(disc, critic))
    wh.archive_policy(CLUSTER_POLICY, "R-c0", ["2016-04", "2016-05"])
    wh.save_policy(CLUSTER_POLICY, "R-c0", new_policy(expert, False, cfg, seed=2), {"months": ["2016-04", "2016-05"]},
                   learners=_learners(expert, 5))
    started = choose_warm_start(wh.policy_versions(CLUSTER_POLICY, "R-c0"), ("2016-04", "2016-05"),
                                expert.obs_names(False)).record
    assert started["dir"] == "2016-04_2016-04_1"
    ctx = dg.build_asset_context()
    got = _warm_learners(ctx, wh, CLUSTER_POLICY, "R-c0", started, "cpu")
    assert all(torch.equal(got["disc"][k], v) for k, v in disc.state_dict().items())
    assert all(torch.equal(got["critic"][k], v) for k, v in critic.state_dict().items())
    # the recorded policy gone, or another one under its name since the BC started: D and the critic start fresh
    assert _warm_learners(ctx, wh, CLUSTER_POLICY, "R-c0", {**started, "dir": "2016-03_2016-03_1"}, "cpu") is None
    assert _warm_learners(ctx, wh, CLUSTER_POLICY, "R-c0", {**started, "months": ["2016-03"]}, "cpu") is None
