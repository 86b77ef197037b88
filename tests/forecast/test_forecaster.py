"""The forecaster on the GAIL toy world: a start's forecast does not depend on the batch it is made in, reused
rollouts give what new ones give, and nothing goes below the ground."""

import numpy as np
import torch

from pipeline.forecast.forecaster import ForecastStarts, forecast_starts
from pipeline.forecast.ground import GroundFloor
from pipeline.forecast.spec import PRIOR_SPEC
from pipeline.predict.settings import MULT_POLICIES, MULT_POLICIES_MEAN, ONE_POLICY, ONE_POLICY_MEAN

torch.set_num_threads(1)


def _forecast(toy, starts, spec=PRIOR_SPEC, **kw):
    return forecast_starts(spec, toy["models"], toy["route"], starts, toy["weather"], 4, consensus=True,
                           means=[MULT_POLICIES_MEAN, ONE_POLICY_MEAN], medians=[MULT_POLICIES, ONE_POLICY],
                           max_steps=120, **kw)


def _same(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_a_start_forecast_alone_is_the_same_bit_for_bit_as_among_the_others(toy):
    everything = _forecast(toy, toy["starts"])
    n = everything.pooled.n_runs
    for i in (0, 5):
        alone = _forecast(toy, toy["starts"].subset([i]))
        assert _same(alone.pooled.tracks, everything.pooled.tracks[i * n:(i + 1) * n])
        assert np.array_equal(alone.pooled.reached, everything.pooled.reached[i * n:(i + 1) * n])
        assert np.array_equal(alone.consensus[0], everything.consensus[i])
        for name in (MULT_POLICIES_MEAN, ONE_POLICY_MEAN):
            assert np.array_equal(alone.mean[name][0], everything.mean[name][i])
        for name, tracks in everything.medians.items():
            assert np.array_equal(alone.medians[name][0], tracks[i])
    # the batch size of the rollouts does not matter either
    small = _forecast(toy, toy["starts"], batch_starts=3)
    assert _same(small.pooled.tracks, everything.pooled.tracks) and _same(small.consensus, everything.consensus)


def test_reused_rollouts_give_what_new_ones_give(toy):
    first = _forecast(toy, toy["starts"])
    wider = PRIOR_SPEC.replace(time_spread=2.0, alt_spread=1.6, approach_radius_m=30_000.0,
                               consensus_weights=(("Medoid", 0.7), ("MultPolicies-MeanAction", 0.3)))
    reused = _forecast(toy, toy["starts"], wider, reuse=first.rollouts)
    fresh = _forecast(toy, toy["starts"], wider)
    assert _same(reused.pooled.tracks, fresh.pooled.tracks) and _same(reused.consensus, fresh.consensus)
    assert not _same(reused.pooled.tracks, first.pooled.tracks)
    other_noise = _forecast(toy, toy["starts"], PRIOR_SPEC.replace(sampling_log_std=0.2), reuse=first.rollouts)
    assert not _same(other_noise.pooled.tracks, first.pooled.tracks)  # another rollout key: rolled out again


def test_no_forecast_point_goes_below_the_ground(toy):
    route = toy["route"]
    s = toy["starts"]
    low = ForecastStarts(s.xyz.copy(), s.time_s, s.elapsed_s, s.metar, s.cluster, s.seed)
    low.xyz[:, 2] = 30.0  # every start just above sea level: the policies' first steps go below without the floor
    noisy = PRIOR_SPEC.replace(sampling_log_std=1.5, near_log_std=None)
    ground = GroundFloor.for_route(route, noisy.floor_radius_m)
    fc = _forecast(toy, low, noisy)
    floors = low.destination_floor_m(route)
    below = 0
    for i in range(len(low)):
        runs, _ = fc.pooled.of(i)
        for track in [*runs, fc.consensus[i], fc.mean[MULT_POLICIES_MEAN][i], *(m[i] for m in fc.medians.values())]:
            g = ground.at(track[:, 0], track[:, 1], floors[i])
            below += int((track[:, 2] < g - 1e-6).sum())
    assert below == 0
    free = _forecast(toy, low, noisy.replace(ground_floor=False))
    runs = np.concatenate(free.pooled.tracks)
    assert (runs[:, 2] < 0).any()  # without the floor the same runs do go below sea level
