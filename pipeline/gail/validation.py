"""A policy's accuracy on held-out flights during training: the score the stopping rule watches.

The held-out flights are the route's calibration flights (``pipeline.cluster.split``: never training, never
test flights) of the policy's cluster (MultPolicies) or route (OnePolicy). Each is started at the fractions
``GailConfig.eval_fractions`` of its points (the evaluation's start rule, paper §5.1: point k = round(M·(n − 1))),
rolled out once with the mean action (no noise, so the score moves only with the policy), and scored against the
actual points after the start with the evaluation's own DTW-matched 3-D RMSE (``pipeline.evaluate.metrics``).
The score is the mean over starts; a run that leaves the region or reaches the point cap is scored as it is
(its points are there to be matched), so a policy that flies away scores badly rather than being skipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pipeline.config import RouteConfig
from pipeline.evaluate.metrics import score_predictions
from pipeline.gail.expert import ExpertSet
from pipeline.gail.networks import GaussianPolicy
from pipeline.gail.rollout import StartBatch, rollout
from pipeline.gail.weather_torch import TorchWeather


@dataclass(frozen=True)
class HeldOutStarts:
    """Start states of the held-out flights and the actual points after each."""

    flight_ids: tuple[str, ...]
    start: StartBatch
    """One row per (flight, fraction)."""
    actual: list[np.ndarray]
    """(m, 3) lon_deg, lat_deg, alt_m after each start, in start order."""
    arrival_time_s: np.ndarray
    fractions: tuple[float, ...]

    def __len__(self) -> int:
        return len(self.actual)


def held_out_starts(expert: ExpertSet, fractions: tuple[float, ...], max_flights: int,
                    seed: int = 0) -> HeldOutStarts | None:
    """The starts of up to ``max_flights`` flights of ``expert`` (drawn with ``seed`` when there are more) at each
    of ``fractions``; None when there is no flight with a point after its start."""
    flights = np.arange(expert.n_flights)
    if len(flights) > max_flights:
        flights = np.sort(np.random.default_rng(seed).choice(flights, size=max_flights, replace=False))
    idx, actual, arrival, metar_rows, kept = [], [], [], [], set()
    for f in flights:
        n = int(expert.offsets[f + 1] - expert.offsets[f])
        for m in fractions:
            k = int(round(m * (n - 1)))
            if k >= n - 1:
                continue
            p = int(expert.offsets[f]) + k
            idx.append(p)
            actual.append(expert.positions(int(f))[k + 1:])
            arrival.append(float(expert.time_s[expert.offsets[f + 1] - 1]))
            metar_rows.append(int(f))
            kept.add(int(f))
    if not idx:
        return None
    idx = np.asarray(idx)
    metar = None if expert.metar is None else expert.metar[np.asarray(metar_rows)]
    start = StartBatch(expert.lon_deg[idx], expert.lat_deg[idx], expert.alt_m[idx], expert.time_s[idx],
                       expert.elapsed_s[idx], metar)
    return HeldOutStarts(tuple(expert.flight_ids[f] for f in sorted(kept)), start, actual, np.asarray(arrival),
                         tuple(float(m) for m in fractions))


def held_out_table(policy: GaussianPolicy, starts: HeldOutStarts, weather: TorchWeather | None, route: RouteConfig,
                   *, max_steps: int, box_margin_deg: float, device: str | torch.device = "cpu"):
    """Mean-action rollouts of ``policy`` from every start, scored against the actual points after it: one row per
    start (``pipeline.evaluate.metrics.METRIC_COLUMNS``), and whether each run reached the destination."""
    start = starts.start
    if not policy.uses_metar:
        start = StartBatch(start.lon_deg, start.lat_deg, start.alt_m, start.time_s, start.elapsed_s, None)
    was_training = policy.training
    policy.eval()
    try:
        res = rollout(policy, weather, route, start, 1, torch.Generator(device=device).manual_seed(0),
                      max_steps=max_steps, deterministic=True, box=route.bbox.padded(box_margin_deg), device=device)
    finally:
        policy.train(was_training)
    predicted = [res.positions[i, 1:max(int(res.lengths[i]), 2)] for i in range(len(starts))]
    # a run that ended at its start (left the region at once) is scored by its start point
    predicted = [p if np.isfinite(p).all() else res.positions[i, :1] for i, p in enumerate(predicted)]
    table = score_predictions(predicted, starts.actual, np.arange(len(starts)), start.time_s,
                              starts.arrival_time_s, route.dt_s)
    return table, res.reached


def held_out_score(policy: GaussianPolicy, starts: HeldOutStarts, weather: TorchWeather | None, route: RouteConfig,
                   *, max_steps: int, box_margin_deg: float, device: str | torch.device = "cpu") -> dict[str, float]:
    """``held_out_table``'s means over starts: ``dtw_mean_m`` (the score of the stopping rule, module doc),
    ``rmse_3d_m`` (the paper's DTW-matched 3-D RMSE) and the fraction that reached the destination."""
    table, reached = held_out_table(policy, starts, weather, route, max_steps=max_steps,
                                    box_margin_deg=box_margin_deg, device=device)
    return {"dtw_mean_m": float(table["dtw_mean_m"].mean()), "rmse_3d_m": float(table["rmse_3d_m"].mean()),
            "reached_fraction": float(reached.mean()), "n_starts": int(len(starts))}
