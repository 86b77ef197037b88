"""Expert demonstrations (paper §3): enriched trajectories as state-action pairs.

A state is (lon, lat, alt, t) with t the seconds since the flight's first point, plus the six NOAA features
at that point (§5.1); OnePolicy appends the five destination METAR features. The action of point k is the
position difference to point k+1 (Δlon, Δlat, Δalt) over one Δt, so the last point has no action.

Without GRIB the state has no NOAA block, without METAR OnePolicy has no METAR block (``pipeline.inputs``): the
layout follows the inputs present, nothing stands in for an absent one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.features import METAR_FEATURES, NOAA_FEATURES
from pipeline.inputs import InputSet

STATE_FEATURES = ("lon_deg", "lat_deg", "alt_m", "elapsed_s")
ACTION_NAMES = ("dlon_deg", "dlat_deg", "dalt_m")
POSITION_COLUMNS = ("flight_id", "step", "time_s", "lon_deg", "lat_deg", "alt_m")
REQUIRED_COLUMNS = (*POSITION_COLUMNS, *NOAA_FEATURES)


class ExpertDataError(ValueError):
    """Enriched trajectories that cannot be used as demonstrations; the message names the flight."""


def obs_names(uses_metar: bool, uses_noaa: bool = True) -> tuple[str, ...]:
    """Observation layout: the paper's G input (§5.1), plus METAR for OnePolicy; ``uses_noaa`` False (a lake
    without GRIB) leaves the NOAA block out."""
    return STATE_FEATURES + (NOAA_FEATURES if uses_noaa else ()) + (METAR_FEATURES if uses_metar else ())


@dataclass(frozen=True)
class ExpertSet:
    """Trajectories as flat per-point arrays; flight f spans points ``offsets[f]:offsets[f+1]``."""

    flight_ids: tuple[str, ...]
    offsets: np.ndarray
    lon_deg: np.ndarray
    lat_deg: np.ndarray
    alt_m: np.ndarray
    time_s: np.ndarray
    elapsed_s: np.ndarray
    noaa: np.ndarray | None
    """[P, 6] in ``NOAA_FEATURES`` order; None without GRIB."""
    metar: np.ndarray | None
    """[F, 5] destination METAR features per flight (NaN-free); None when the table has none."""

    @property
    def n_flights(self) -> int:
        return len(self.flight_ids)

    @property
    def has_noaa(self) -> bool:
        return self.noaa is not None

    @property
    def has_metar(self) -> bool:
        return self.metar is not None

    def obs_names(self, uses_metar: bool) -> tuple[str, ...]:
        """The layout ``observations(uses_metar)`` returns."""
        return obs_names(uses_metar, self.has_noaa)

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)

    def pair_points(self) -> np.ndarray:
        """Index of every point that has an action (all but each flight's last)."""
        keep = np.ones(self.offsets[-1], dtype=bool)
        keep[self.offsets[1:] - 1] = False
        return np.flatnonzero(keep)

    def flight_of_point(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_flights), self.lengths)

    def observations(self, uses_metar: bool, points: np.ndarray | None = None) -> np.ndarray:
        """[n, obs_dim] float32 raw observations at ``points`` (default: all pair points)."""
        idx = self.pair_points() if points is None else points
        cols = [self.lon_deg[idx], self.lat_deg[idx], self.alt_m[idx], self.elapsed_s[idx]]
        obs = np.column_stack(cols + ([self.noaa[idx]] if self.noaa is not None else []))
        if uses_metar:
            if self.metar is None:
                raise ExpertDataError("these demonstrations have no METAR features (a lake without METAR): "
                                      "train without the METAR block (uses_metar=False)")
            obs = np.column_stack([obs, self.metar[self.flight_of_point()[idx]]])
        return obs.astype(np.float32)

    def actions(self, points: np.ndarray | None = None) -> np.ndarray:
        """[n, 3] raw actions (Δlon_deg, Δlat_deg, Δalt_m) per Δt at ``points``."""
        idx = self.pair_points() if points is None else points
        return np.column_stack([
            self.lon_deg[idx + 1] - self.lon_deg[idx],
            self.lat_deg[idx + 1] - self.lat_deg[idx],
            self.alt_m[idx + 1] - self.alt_m[idx],
        ]).astype(np.float32)

    def subset(self, flights: np.ndarray) -> ExpertSet:
        """The flights with the given indices, in that order."""
        parts = [np.arange(self.offsets[f], self.offsets[f + 1]) for f in flights]
        idx = np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)
        lengths = self.lengths[flights]
        return ExpertSet(
            flight_ids=tuple(self.flight_ids[f] for f in flights),
            offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            lon_deg=self.lon_deg[idx], lat_deg=self.lat_deg[idx], alt_m=self.alt_m[idx],
            time_s=self.time_s[idx], elapsed_s=self.elapsed_s[idx],
            noaa=None if self.noaa is None else self.noaa[idx],
            metar=None if self.metar is None else self.metar[flights],
        )

    def positions(self, f: int) -> np.ndarray:
        """[n, 3] (lon, lat, alt) of flight f."""
        s = slice(self.offsets[f], self.offsets[f + 1])
        return np.column_stack([self.lon_deg[s], self.lat_deg[s], self.alt_m[s]])


def expert_from_enriched(df: pd.DataFrame, flight_ids=None, source: str = "enriched_trajectories",
                         inputs: InputSet | None = None) -> ExpertSet:
    """Build demonstrations from enriched trajectory rows (docs/architecture.md), optionally only some flights.

    ``inputs`` (``pipeline.inputs.InputSet``; default: both blocks) says which weather blocks to read: the NOAA
    block is required when ``inputs.noaa``, else left out (even where the table has it); the METAR block is read
    when ``inputs.metar`` and the table has it (OnePolicy then needs it), else None.

    Raises ``ExpertDataError`` naming ``source`` and the flight when a flight has fewer than two points,
    non-consecutive steps, non-increasing time or non-finite positions/features.
    """
    inputs = InputSet() if inputs is None else inputs
    missing = [c for c in (REQUIRED_COLUMNS if inputs.noaa else POSITION_COLUMNS) if c not in df.columns]
    if missing:
        raise ExpertDataError(f"{source}: missing column(s) {missing}")
    if flight_ids is not None:
        wanted = set(map(str, flight_ids))
        df = df[df["flight_id"].astype(str).isin(wanted)]
        absent = wanted - set(df["flight_id"].astype(str))
        if absent:
            raise ExpertDataError(f"{source}: {len(absent)} requested flight(s) have no rows, e.g. {sorted(absent)[:3]}")
    if df.empty:
        raise ExpertDataError(f"{source}: no trajectory rows to learn from")
    df = df.sort_values(["flight_id", "step"], kind="stable")
    fid = df["flight_id"].astype(str).to_numpy()
    starts = np.flatnonzero(np.r_[True, fid[1:] != fid[:-1]])
    offsets = np.r_[starts, len(df)].astype(np.int64)
    lengths = np.diff(offsets)
    step = df["step"].to_numpy(np.int64)
    time_s = df["time_s"].to_numpy(np.float64)
    pos = df[["lon_deg", "lat_deg", "alt_m"]].to_numpy(np.float64)
    noaa = df[list(NOAA_FEATURES)].to_numpy(np.float64) if inputs.noaa else np.zeros((len(df), 0))
    first = np.repeat(offsets[:-1], lengths)
    new_flight = np.zeros(len(df), dtype=bool)
    new_flight[offsets[:-1]] = True
    bad_step = ~new_flight & (np.r_[0, np.diff(step)] != 1)
    bad_time = ~new_flight & (np.r_[1.0, np.diff(time_s)] <= 0)
    bad_val = ~np.isfinite(pos).all(1) | ~np.isfinite(noaa).all(1) | ~np.isfinite(time_s)
    for mask, what in ((bad_step, "non-consecutive step"), (bad_time, "non-increasing time_s"),
                       (bad_val, "non-finite position, time or NOAA feature")):
        if mask.any():
            j = int(np.flatnonzero(mask)[0])
            raise ExpertDataError(f"{source}: flight {fid[j]!r} step {step[j]}: {what}")
    if (lengths < 2).any():
        f = int(np.flatnonzero(lengths < 2)[0])
        raise ExpertDataError(f"{source}: flight {fid[offsets[f]]!r} has {lengths[f]} point(s); need ≥ 2")
    metar = None
    if inputs.metar and all(c in df.columns for c in METAR_FEATURES):
        metar = df[list(METAR_FEATURES)].to_numpy(np.float64)[offsets[:-1]]
        if not np.isfinite(metar).all():
            f = int(np.flatnonzero(~np.isfinite(metar).all(1))[0])
            raise ExpertDataError(f"{source}: flight {fid[offsets[f]]!r} has non-finite METAR features")
        metar = metar.astype(np.float32)
    return ExpertSet(
        flight_ids=tuple(fid[offsets[:-1]]),
        offsets=offsets,
        lon_deg=pos[:, 0], lat_deg=pos[:, 1], alt_m=pos[:, 2],
        time_s=time_s, elapsed_s=time_s - time_s[first],
        noaa=noaa.astype(np.float32) if inputs.noaa else None, metar=metar,
    )
