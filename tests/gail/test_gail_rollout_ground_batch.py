"""Rollouts above the route's ground floor everywhere, and a start's runs independent of the batch it is in."""

import dataclasses

import numpy as np
import pytest
import torch

from pipeline.airports import Airport
from pipeline.forecast.ground import GroundFloor
from pipeline.gail.bc import new_policy
from pipeline.gail.config import GailConfig
from pipeline.gail.rollout import NOISE_BLOCK_STEPS, StartBatch, rollout
from pipeline.predict.policies import roll_policy


def _diving_policy(expert, descent_m=200.0, log_std=None):
    """A policy whose mean step is ``descent_m`` straight down (network zeroed)."""
    pol = new_policy(expert, False, GailConfig.from_preset("ci"), seed=0)
    with torch.no_grad():
        for p in pol.net.parameters():
            p.zero_()
        pol.act_norm.mean.copy_(torch.tensor([0.0, 0.0, -descent_m]))
        if log_std is not None:
            pol.log_std.fill_(log_std)
    return pol


def _starts(expert, idx):
    return StartBatch(expert.lon_deg[idx], expert.lat_deg[idx], expert.alt_m[idx], expert.time_s[idx],
                      expert.elapsed_s[idx])


def _valid_points(res):
    pts = [res.positions[i, 1:res.lengths[i]] for i in range(len(res.lengths))]
    return np.concatenate(pts)


def test_with_the_ground_no_point_goes_below_it_near_the_origin_or_anywhere(expert, weather, route):
    dest = route.destination
    origin = Airport("TOYO", "toy origin", dest.lat_deg, dest.lon_deg + 1.5, 150.0)
    with_origin = dataclasses.replace(route, origin=origin)
    ground = GroundFloor.for_route(with_origin)
    # just after take-off at the origin, 85 km out in the open, and 8 km from the destination
    lon = np.array([origin.lon_deg, dest.lon_deg + 0.8, dest.lon_deg + 0.1])
    start = StartBatch(lon, np.full(3, dest.lat_deg), np.array([200.0, 1500.0, 1500.0]),
                       np.full(3, expert.time_s[0]), np.zeros(3))
    floor = np.array([dest.elevation_m - 40.0] * 3)  # the destination's floor under a high QNH
    pol = _diving_policy(expert)
    free = rollout(pol, weather, with_origin, start, 1, torch.Generator(), max_steps=30, deterministic=True)
    assert free.positions[:, -1, 2].max() < -3000.0  # nothing holds the paper's environment up
    held = rollout(pol, weather, with_origin, start, 1, torch.Generator(), max_steps=30, deterministic=True,
                   floor_m=floor, ground=ground)
    pts = _valid_points(held)
    assert (pts[:, 2] >= ground.at(pts[:, 0], pts[:, 1], dest.elevation_m - 40.0)).all()
    assert held.positions[0, 1:, 2] == pytest.approx(150.0)  # held at the origin's field elevation
    assert held.positions[1, -1, 2] == 0.0  # in the open: sea level, the floor without a terrain model
    assert held.positions[2, 1:held.lengths[2], 2].min() == pytest.approx(dest.elevation_m - 40.0)
    # noisy runs, and runs that stop at different steps (the floor follows the batch's compaction)
    noisy = _diving_policy(expert, 100.0, log_std=2.0)
    res = rollout(noisy, weather, with_origin, start, 16, torch.Generator().manual_seed(1), max_steps=200,
                  floor_m=floor, ground=ground)
    assert len(set(res.lengths.tolist())) > 1
    pts = _valid_points(res)
    assert (pts[:, 2] >= ground.at(pts[:, 0], pts[:, 1], dest.elevation_m - 40.0)).all()
    via = roll_policy(pol, weather, with_origin, start, 1, torch.Generator(), deterministic=True, max_steps=30,
                      floor_m=floor, ground=ground)
    assert (_valid_points(via)[:, 2] >= 0.0).all()


@pytest.mark.parametrize("deterministic", [False, True])
def test_a_starts_runs_do_not_depend_on_the_other_starts_in_the_batch(expert, weather, route, deterministic):
    pol = new_policy(expert, False, GailConfig.from_preset("ci"), seed=0)
    idx = np.array([expert.offsets[j] + 5 for j in range(8)])
    n_runs = 3

    def gens(ii):
        return [torch.Generator().manual_seed(100 + int(i)) for i in ii]

    kw = dict(max_steps=2 * NOISE_BLOCK_STEPS + 40, deterministic=deterministic, noise_correlation=0.5,
              near_noise=(30_000.0, 0.5), floor_m=np.full(8, route.destination.elevation_m),
              ground=GroundFloor.for_route(route))
    if deterministic:
        kw["batch_invariant"] = True
    batch = rollout(pol, weather, route, _starts(expert, idx), n_runs, torch.Generator(), start_generators=gens(idx),
                    **kw)
    assert batch.lengths.max() > NOISE_BLOCK_STEPS + 1  # the runs draw from more than one block
    kw["floor_m"] = kw["floor_m"][:1]
    for i in (0, 3, 7):
        alone = rollout(pol, weather, route, _starts(expert, idx[i:i + 1]), n_runs, torch.Generator(),
                        start_generators=gens(idx[i:i + 1]), **kw)
        rows = slice(i * n_runs, (i + 1) * n_runs)
        assert np.array_equal(alone.lengths, batch.lengths[rows])
        assert np.array_equal(alone.outcome, batch.outcome[rows])
        t = alone.positions.shape[1]
        assert np.array_equal(alone.positions, batch.positions[rows, :t], equal_nan=True)
        assert np.isnan(batch.positions[rows, t:]).all()
    if not deterministic:
        assert not np.array_equal(batch.positions[0, 1:3], batch.positions[1, 1:3])  # runs of a start differ


def test_a_starts_noise_is_its_own_generators_blocks(expert, weather, route):
    pol = new_policy(expert, False, GailConfig.from_preset("ci"), seed=0)
    with torch.no_grad():  # mean action 0 (normalised): every step is the noise itself
        for p in pol.net.parameters():
            p.zero_()
        pol.log_std.fill_(-3.0)
    idx = np.array([expert.offsets[0], expert.offsets[1]])
    steps = NOISE_BLOCK_STEPS + 10
    res = rollout(pol, weather, route, _starts(expert, idx), 2, torch.Generator(), max_steps=steps + 1,
                  compact_below=0.0, start_generators=[torch.Generator().manual_seed(s) for s in (5, 6)])
    assert (res.lengths == steps + 1).all()
    scale = pol.act_norm.std.numpy() * float(torch.exp(pol.log_std))
    noise = (np.diff(res.positions, axis=1) - pol.act_norm.mean.numpy()) / scale  # [4, steps, 3]
    for i, seed in enumerate((5, 6)):
        g = torch.Generator().manual_seed(seed)
        want = torch.cat([torch.randn((NOISE_BLOCK_STEPS, 2, 3), generator=g, dtype=torch.float32)
                          for _ in range(2)])[:steps].numpy()  # [steps, run, 3]
        np.testing.assert_allclose(noise[2 * i:2 * i + 2], want.transpose(1, 0, 2), atol=1e-3)
    with pytest.raises(ValueError, match="one generator per start"):
        rollout(pol, weather, route, _starts(expert, idx), 2, torch.Generator(), start_generators=[torch.Generator()])


@pytest.mark.parametrize("deterministic", [False, True])
def test_policies_rolled_out_together_give_each_its_runs_alone(expert, weather, route, deterministic):
    """A joint rollout of two policies with different observation layouts and ending rules equals each alone."""
    from pipeline.gail.rollout import RolloutPart, rollout_parts

    assert expert.has_metar
    cfg = GailConfig.from_preset("ci")
    plain, with_metar = new_policy(expert, False, cfg, seed=0), new_policy(expert, True, cfg, seed=1)
    a_idx = np.array([expert.offsets[j] + 5 for j in range(3)])
    b_flights = np.arange(3, 8)
    b_idx = np.array([expert.offsets[j] + 9 for j in b_flights])
    n_runs = 4

    def part(policy, idx, box, max_steps, metar, runs=None, mean=None):
        start = StartBatch(expert.lon_deg[idx], expert.lat_deg[idx], expert.alt_m[idx], expert.time_s[idx],
                           expert.elapsed_s[idx], expert.metar[b_flights] if metar else None)
        return RolloutPart(policy, start, route, max_steps, box, np.full(len(idx), route.destination.elevation_m),
                           [torch.Generator().manual_seed(7 + int(i)) for i in idx], runs, mean)

    kw = dict(deterministic=deterministic, noise_correlation=0.3, near_noise=(30_000.0, 0.5),
              ground=GroundFloor.for_route(route), batch_invariant=True)
    for second_box, second_steps in [(None, NOISE_BLOCK_STEPS + 30), (route.bbox.padded(0.5), NOISE_BLOCK_STEPS + 50)]:
        def parts_(box, steps):  # the third: mean-action tracks (one run, no draws) beside the sampled runs
            return [part(plain, a_idx, None, NOISE_BLOCK_STEPS + 30, False),
                    part(with_metar, b_idx, box, steps, True),
                    part(plain, b_idx, None, NOISE_BLOCK_STEPS + 30, False, runs=1, mean=True)]
        parts = parts_(second_box, second_steps)
        joint = rollout_parts(parts, weather, n_runs, **kw)
        fresh = parts_(second_box, second_steps)
        assert len(joint[2].lengths) == len(b_idx)
        for together, p in zip(joint, fresh, strict=True):
            alone = rollout_parts([p], weather, n_runs, **kw)[0]
            assert np.array_equal(together.lengths, alone.lengths)
            assert np.array_equal(together.outcome, alone.outcome)
            assert np.array_equal(together.positions, alone.positions, equal_nan=True)
            assert together.positions.shape[1] == together.lengths.max()
    with pytest.raises(ValueError, match="same destination"):
        other = dataclasses.replace(route, destination=dataclasses.replace(route.destination,
                                                                           lon_deg=route.destination.lon_deg + 1))
        rollout_parts([parts[0], dataclasses.replace(parts[1], route=other)], weather, n_runs, **kw)
