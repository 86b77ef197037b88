"""Warm starts of a retraining (``pipeline.gail.warm``): which saved policy a new month starts from, and the
warehouse's history of replaced policies that makes a rerun start from the same one."""

import numpy as np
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
