"""The rollout segment's bookkeeping (buffers written by the environment, ended episodes found once after the
last step) against the environment's own per-step results."""

import numpy as np
import pytest
import torch

from pipeline.gail.bc import new_policy
from pipeline.gail.config import GailConfig
from pipeline.gail.env import RUNNING, TrajectoryEnv
from pipeline.gail.iteration import sample_segment


def _stepwise(env, pol, n_steps, gen):
    """The segment's contents collected step by step from ``StepResult``, with the same random draws."""
    n = env.n_envs
    rows = {k: [] for k in ("obs", "act_n", "progress", "outcome", "n_points", "ended_rows", "ended_obs",
                            "ended_progress")}
    widths = [pol.obs_dim, *pol.hidden, 3]
    for t in range(n_steps):
        rows["obs"].append(env.state.obs.clone())
        rows["progress"].append(env.progress.clone())
        out = [torch.empty(n, w) for w in widths] + [torch.empty(n, 3)]
        act_raw, act_n, _ = pol.act_with_activations(env.state.obs, gen, out=out)
        rows["act_n"].append(act_n.clone())
        res = env.step(act_raw)
        rows["outcome"].append(res.outcome.clone())
        rows["n_points"].append(res.n_points.float())
        rows["ended_rows"].append(res.ended + t * n)
        rows["ended_obs"].append(res.final_obs[res.ended])
        rows["ended_progress"].append(res.final_progress[res.ended])
    return rows


@pytest.mark.parametrize("uses_metar, masked", [(False, False), (True, False), (False, True), (True, True)])
def test_segment_holds_what_the_steps_returned(expert, weather, route, uses_metar, masked):
    pol = new_policy(expert, uses_metar, GailConfig.from_preset("ci"), seed=0)
    n, n_steps, max_points = 48, 25, 9  # short episodes: most end, several times, inside the segment
    envs = [TrajectoryEnv(expert, weather, route, n, max_points, uses_metar, torch.Generator().manual_seed(4),
                          masked_restarts=masked) for _ in range(2)]
    seg = sample_segment(envs[0], pol, n_steps, envs[0].generator)
    ref = _stepwise(envs[1], pol, n_steps, envs[1].generator)
    assert (torch.stack(ref["outcome"]) != RUNNING).sum() > n  # restarts happened
    torch.testing.assert_close(seg.obs, torch.cat(ref["obs"]), rtol=0, atol=0)
    torch.testing.assert_close(seg.act_n, torch.cat(ref["act_n"]), rtol=0, atol=0)
    torch.testing.assert_close(seg.progress, torch.cat(ref["progress"]), rtol=0, atol=0)
    assert torch.equal(seg.outcome, torch.stack(ref["outcome"]))
    torch.testing.assert_close(seg.n_points, torch.stack(ref["n_points"]), rtol=0, atol=0)
    assert torch.equal(seg.ended_rows, torch.cat(ref["ended_rows"]))
    torch.testing.assert_close(seg.ended_obs, torch.cat(ref["ended_obs"]), rtol=0, atol=0)
    torch.testing.assert_close(seg.ended_progress, torch.cat(ref["ended_progress"]), rtol=0, atol=0)
    torch.testing.assert_close(seg.last_obs, envs[1].state.obs, rtol=0, atol=0)
    if uses_metar:  # every episode carries the METAR of the flight it started from, across restarts
        flights = {tuple(np.round(r, 5)) for r in expert.metar}
        assert all(tuple(np.round(r, 5)) in flights for r in envs[0].state.metar.numpy())
        torch.testing.assert_close(envs[0].state.obs[:, -5:], envs[0].state.metar, rtol=0, atol=0)


def test_checkpointed_episodes_continue_as_the_uninterrupted_ones(expert, weather, route):
    pol = new_policy(expert, False, GailConfig.from_preset("ci"), seed=0)
    a = TrajectoryEnv(expert, weather, route, 32, 11, False, torch.Generator().manual_seed(8))
    sample_segment(a, pol, 7, a.generator)
    saved, gen_state = a.state_dict(), a.generator.get_state()
    assert set(saved) == {"lon", "lat", "alt", "elapsed_s", "time_s", "n_points", "obs"}
    first = sample_segment(a, pol, 9, a.generator)
    b = TrajectoryEnv(expert, weather, route, 32, 11, False, torch.Generator().manual_seed(99))
    b.load_state_dict(saved)
    b.generator.set_state(gen_state)
    second = sample_segment(b, pol, 9, b.generator)
    for f in ("obs", "act_n", "outcome", "ended_rows", "ended_obs", "last_obs"):
        assert torch.equal(getattr(first, f), getattr(second, f)), f


def test_masked_restarts_start_from_expert_points_and_reproduce(expert, weather, route):
    """The restarts that never wait for the device: ended episodes get a fresh expert start (its observation
    tabulated at construction), running ones keep theirs, and the same seed gives the same segment."""
    pol = new_policy(expert, False, GailConfig.from_preset("ci"), seed=0)
    envs = [TrajectoryEnv(expert, weather, route, 40, 6, False, torch.Generator().manual_seed(2), masked_restarts=True)
            for _ in range(2)]
    segs = [sample_segment(e, pol, 13, e.generator) for e in envs]
    for f in ("obs", "act_n", "outcome", "ended_rows", "ended_obs", "last_obs"):
        assert torch.equal(getattr(segs[0], f), getattr(segs[1], f)), f
    env = envs[0]
    starts = {tuple(r) for r in np.round(env._start_obs.numpy(), 4)}
    state_before = env.state
    act = torch.zeros(40, 3)
    act[::3, 0] = 5.0  # a third leave the box
    res = env.step(act)
    fresh = env.state.n_points == 1
    assert torch.equal(fresh, res.done) and bool(res.done.any()) and not bool(res.done.all())
    assert all(tuple(r) in starts for r in np.round(env.state.obs[fresh].numpy(), 4))
    torch.testing.assert_close(env.state.obs[~fresh], res.final_obs[~fresh], rtol=0, atol=0)
    torch.testing.assert_close(env.state.lon[~fresh], state_before.lon[~fresh], rtol=0, atol=0)
