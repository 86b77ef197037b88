"""Policies trained without GRIB and without METAR: the observation has no NOAA (or METAR) block, the policy
file records its feature set, a rollout needs and touches no weather cube, and a policy that needs an input it
is not given is a clear error. With both inputs the layout stays the paper's."""

import json

import numpy as np
import pytest
import torch

from pipeline.features import METAR_FEATURES, NOAA_FEATURES
from pipeline.gail.bc import new_policy
from pipeline.gail.config import GailConfig
from pipeline.gail.data import TrainingData
from pipeline.gail.expert import STATE_FEATURES, ExpertDataError, expert_from_enriched, obs_names
from pipeline.gail.policy_io import PolicyInputError, check_policy_inputs, load_policy, save_policy
from pipeline.gail.rollout import StartBatch, rollout
from pipeline.gail.train import policy_health, train_bc_policy
from pipeline.gail.trainer import train_gail
from pipeline.inputs import InputSet, WindowInputs


class _NoCube:
    """Stands where a weather cube would be: any look-up fails the test."""

    device = torch.device("cpu")

    def sample(self, *args):
        raise AssertionError("the weather cube was looked up")


def _cfg():
    return GailConfig.from_preset("ci", n_envs=32, samples_per_iteration=320, checkpoint_every=2,
                                  d_warmup_iterations=1)


@pytest.fixture(scope="module")
def radar_only_df(flights_df):
    """The toy flights as a lake without GRIB and METAR enriches them: no weather columns at all."""
    return flights_df.drop(columns=[*NOAA_FEATURES, *METAR_FEATURES])


@pytest.fixture(scope="module")
def bare_expert(radar_only_df):
    return expert_from_enriched(radar_only_df, inputs=InputSet(noaa=False, metar=False))


def _starts(expert, uses_metar=False):
    idx = expert.offsets[:-1][:3]
    f = np.arange(3)
    return StartBatch(expert.lon_deg[idx], expert.lat_deg[idx], expert.alt_m[idx], expert.time_s[idx],
                      expert.elapsed_s[idx], expert.metar[f] if uses_metar else None)


def test_with_both_inputs_the_layout_is_the_papers(expert):
    assert obs_names(True) == STATE_FEATURES + NOAA_FEATURES + METAR_FEATURES
    assert expert.obs_names(True) == obs_names(True) and expert.obs_names(False) == STATE_FEATURES + NOAA_FEATURES
    policy = new_policy(expert, True, _cfg(), seed=0)
    assert policy.uses_noaa and policy.uses_metar and policy.obs_dim == 15


def test_a_policy_without_grib_has_no_noaa_block_and_records_it(bare_expert, tmp_path):
    assert not bare_expert.has_noaa and not bare_expert.has_metar
    obs = bare_expert.observations(False)
    assert obs.shape[1] == len(STATE_FEATURES)
    policy = new_policy(bare_expert, False, _cfg(), seed=0)
    assert policy.obs_names == STATE_FEATURES and not policy.uses_noaa and not policy.uses_metar
    save_policy(policy, tmp_path / "p", {"route": "toy"})
    doc = json.loads((tmp_path / "p" / "policy.json").read_text())
    assert doc["uses_noaa"] is False and doc["inputs"]["absent"] == ["grib", "metar"]
    assert doc["inputs"]["inputs"] == "radar; no GRIB; no METAR"
    back = load_policy(tmp_path / "p")
    assert back.obs_names == STATE_FEATURES and not back.uses_noaa
    obs_t = torch.as_tensor(obs[:5])
    torch.testing.assert_close(back.mean_n(obs_t), policy.mean_n(obs_t))


def test_a_recorded_feature_set_that_disagrees_with_the_layout_is_an_error(bare_expert, tmp_path):
    save_policy(new_policy(bare_expert, False, _cfg(), seed=0), tmp_path / "p")
    js = tmp_path / "p" / "policy.json"
    doc = json.loads(js.read_text())
    js.write_text(json.dumps({**doc, "uses_noaa": True}))
    with pytest.raises(ValueError, match="uses_noaa = True disagrees with its observation layout"):
        load_policy(tmp_path / "p")
    js.write_text(json.dumps({**doc, "obs_names": ["lon_deg", "lat_deg", "elapsed_s", "alt_m"]}))
    with pytest.raises(ValueError, match="none of the known layouts"):
        load_policy(tmp_path / "p")


def test_a_rollout_without_grib_never_touches_a_weather_cube(bare_expert, route):
    policy = new_policy(bare_expert, False, _cfg(), seed=0)
    start = _starts(bare_expert)
    gen = torch.Generator().manual_seed(1)
    res = rollout(policy, None, route, start, 4, gen, max_steps=60)
    assert res.positions.shape[0] == 12 and np.isfinite(res.positions[:, :2]).all()
    again = rollout(policy, _NoCube(), route, start, 4, torch.Generator().manual_seed(1), max_steps=60)
    np.testing.assert_array_equal(again.positions, res.positions)  # a cube given is not read


def test_a_policy_with_the_noaa_block_needs_the_weather(expert, route):
    policy = new_policy(expert, False, _cfg(), seed=0)
    with pytest.raises(ValueError, match="uses the six NOAA features"):
        rollout(policy, None, route, _starts(expert), 1, torch.Generator().manual_seed(0), max_steps=5)
    with pytest.raises(PolicyInputError, match="needs the six NOAA/GFS features"):
        check_policy_inputs(policy, weather=False, metar=True, where="the test policy")
    check_policy_inputs(policy, weather=True, metar=False)  # METAR given or not: this policy takes none


def test_gail_trains_without_grib_and_without_a_cube(bare_expert, route):
    cfg = _cfg()
    res = train_gail(bare_expert, None, route, new_policy(bare_expert, False, cfg, seed=0), cfg, seed=3,
                     n_iterations=2)
    assert [r["iteration"] for r in res.history] == [1, 2]
    assert res.policy.obs_names == STATE_FEATURES
    data = TrainingData(bare_expert, None, route, ("toy",), WindowInputs(InputSet(False, False), ("toy",)))
    health = policy_health(res.policy, data, cfg, seed=0)
    assert health["n_rollouts"] > 0 and health["finite"]


def test_one_policy_without_metar_has_no_metar_block(flights_df, route):
    df = flights_df.drop(columns=list(METAR_FEATURES))
    ex = expert_from_enriched(df, inputs=InputSet(noaa=True, metar=False))
    assert ex.has_noaa and not ex.has_metar
    with pytest.raises(ExpertDataError, match="no METAR features"):
        ex.observations(True)
    data = TrainingData(ex, None, route, ("toy",), WindowInputs(InputSet(True, False), ("toy",), {"metar": ("toy",)}))
    cfg = GailConfig.from_preset("ci", bc_epochs=1, bc_folds=2)
    policy, _ = train_bc_policy(data, cfg, True, seed=0)  # OnePolicy asked for; the lake has no METAR
    assert policy.obs_names == STATE_FEATURES + NOAA_FEATURES and not policy.uses_metar
    assert "METAR" in data.inputs.notes()[0]


def test_the_noaa_block_is_left_out_when_the_lake_lacks_it_in_some_month(flights_df):
    """A month without GRIB read beside one with it: the concatenated table has NaN NOAA values for the first;
    the demonstrations use the feature set present in every month, so no NaN reaches them."""
    half = flights_df["flight_id"].isin(sorted(flights_df["flight_id"].unique())[:6])
    mixed = flights_df.copy()
    mixed.loc[half, list(NOAA_FEATURES)] = np.nan
    with pytest.raises(ExpertDataError, match="non-finite position, time or NOAA feature"):
        expert_from_enriched(mixed)
    ex = expert_from_enriched(mixed, inputs=InputSet(noaa=False, metar=True))
    assert not ex.has_noaa and ex.has_metar and ex.n_flights == flights_df["flight_id"].nunique()
