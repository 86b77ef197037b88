"""The runway configuration in use, read off the feed itself: which clusters (and which landing directions) the
last landings at the destination flew before a prediction time.

An airport's runway configuration changes a few times a day and then holds for hours, so the flights that landed
just before a prediction time say which configuration the next arrival gets. A flight's landing time is its last
trajectory point; a landing counts for a prediction at time t only if it happened strictly before t, and never
the flight being predicted. The features (per prediction time) are, among the last ``n_last`` landings within
``window_s`` before t: the share of each landing direction, the share of each cluster, how many there were (as a
fraction of ``n_last``) and the age of the latest, censored at the window (a prediction with no landing in the
window gets shares 0, count 0 and age = the window: "none within the window", not a made-up value).

A cluster's landing direction is the one the clustering nested it in (``pipeline.cluster.landing``: the flights'
final courses grouped by circular gaps; parallel runways share one direction, opposite ones are 180° apart).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from .landing import group_landing_directions

N_LAST_GRID = (1, 2, 3, 5, 8)
"""Candidates for the number of last landings, chosen on the training flights by cross-validation."""
WINDOW_S_GRID = (2 * 3600.0, 6 * 3600.0, 24 * 3600.0)
"""Candidates for the look-back window (s), chosen with ``N_LAST_GRID``."""


class RunwayInUseError(ValueError):
    """Landing history or prediction times that cannot be used; the message names them."""


def cluster_directions(route_summary: Mapping | None, keys, gap_deg: float) -> dict[str, str]:
    """Cluster key → the name of the landing direction it lands in.

    From the clustering's own landing directions (the route's clusters summary, ``landing_directions``: every
    cluster lies in one, ``pipeline.cluster.landing``); a summary written before clusters were nested in landing
    directions has none, and the clusters' medoid final courses (``approach_course_deg``) are grouped by the same
    circular-gap rule instead. Without either, each cluster is its own direction."""
    keys = list(keys)
    summary = route_summary or {}
    rows = summary.get("landing_directions")
    if rows:
        out = {k: str(row["name"]) for row in rows for k in row.get("cluster_keys", [])}
        missing = sorted(set(keys) - set(out))
        if missing:
            raise RunwayInUseError(f"clusters {missing} are in no landing direction of the clusters summary")
        return {k: out[k] for k in keys}
    courses = summary.get("approach_course_deg")
    if not courses:
        return {k: k for k in keys}
    missing = sorted(set(keys) - set(courses))
    if missing:
        raise RunwayInUseError(f"clusters {missing}: no final-approach course in the clusters summary")
    c = np.array([float(courses[k]) for k in keys])
    if not np.isfinite(c).all():
        bad = [k for k, v in zip(keys, c, strict=True) if not np.isfinite(v)]
        raise RunwayInUseError(f"clusters {bad}: final-approach course not measured; no landing direction")
    grouped = group_landing_directions(c, gap_deg)
    names = grouped.names()
    return {k: names[d] for k, d in zip(keys, grouped.direction, strict=True)}


def landings_table(clusters: pd.DataFrame, points: pd.DataFrame) -> pd.DataFrame:
    """One row per clustered flight: ``flight_id, cluster_key, start_time_s`` (its first point) and
    ``landing_time_s`` (its last point), sorted by landing time. ``points`` needs ``flight_id, time_s``."""
    for what, frame, cols in (("clusters", clusters, ("flight_id", "cluster_key")), ("points", points, ("flight_id", "time_s"))):
        missing = [c for c in cols if c not in frame.columns]
        if missing:
            raise RunwayInUseError(f"{what}: missing columns {missing}")
    times = points.groupby("flight_id")["time_s"].agg(["min", "max"])
    table = clusters[["flight_id", "cluster_key"]].drop_duplicates("flight_id")
    lost = sorted(set(table["flight_id"]) - set(times.index))
    if lost:
        raise RunwayInUseError(f"{len(lost)} clustered flights have no trajectory point, e.g. {lost[:5]}")
    table = table.assign(start_time_s=times.loc[table["flight_id"], "min"].to_numpy(dtype=float),
                         landing_time_s=times.loc[table["flight_id"], "max"].to_numpy(dtype=float))
    return table.sort_values(["landing_time_s", "flight_id"], kind="stable", ignore_index=True)


@dataclass(frozen=True)
class RunwayInUse:
    """How the runway-in-use features are made: the last ``n_last`` landings within ``window_s``."""

    n_last: int
    window_s: float
    cluster_keys: tuple[str, ...]
    directions: Mapping[str, str]
    """Cluster key → landing direction name (``cluster_directions``)."""

    def __post_init__(self) -> None:
        if self.n_last < 1 or not self.window_s > 0:
            raise RunwayInUseError(f"n_last must be ≥ 1 and window_s > 0, got {self.n_last}, {self.window_s}")
        missing = sorted(set(self.cluster_keys) - set(self.directions))
        if missing:
            raise RunwayInUseError(f"clusters {missing} have no landing direction")

    @property
    def direction_names(self) -> tuple[str, ...]:
        return tuple(sorted(set(self.directions[k] for k in self.cluster_keys)))

    @property
    def feature_names(self) -> tuple[str, ...]:
        dirs = tuple(f"runway_share {d}" for d in self.direction_names)
        clusters = tuple(f"runway_share {k}" for k in self.cluster_keys)
        return (*dirs, *clusters, "runway_n_landings", "runway_latest_age_s")

    def features(self, landings: pd.DataFrame, time_s, flight_id=None) -> pd.DataFrame:
        """The features at each prediction time ``time_s`` (epoch s); ``flight_id`` (same length) names the flight
        predicted at each, whose own landing never counts. ``landings``: ``landings_table`` rows."""
        t = np.atleast_1d(np.asarray(time_s, dtype=np.float64))
        if not np.isfinite(t).all():
            raise RunwayInUseError("prediction times: non-finite values")
        own = np.full(len(t), None, dtype=object) if flight_id is None else np.asarray(flight_id, dtype=object)
        if len(own) != len(t):
            raise RunwayInUseError(f"{len(t)} prediction times but {len(own)} flight ids")
        land = landings.sort_values(["landing_time_s", "flight_id"], kind="stable", ignore_index=True)
        lt = land["landing_time_s"].to_numpy(dtype=np.float64)
        ids = land["flight_id"].to_numpy(dtype=object)
        unknown = sorted(set(land["cluster_key"]) - set(self.cluster_keys))
        if unknown:
            raise RunwayInUseError(f"landings of clusters {unknown} that the classifier does not know")
        cidx = pd.Categorical(land["cluster_key"], categories=list(self.cluster_keys)).codes
        dnames = self.direction_names
        didx = np.array([dnames.index(self.directions[k]) for k in self.cluster_keys], dtype=int)[cidx] if len(cidx) \
            else np.zeros(0, dtype=int)
        n_dir, n_cl = len(dnames), len(self.cluster_keys)
        out = np.zeros((len(t), n_dir + n_cl + 2))
        before = np.searchsorted(lt, t, side="left")  # landings [0, before) are strictly earlier
        for r in range(len(t)):
            lo = max(0, before[r] - self.n_last - 1)
            sel = np.arange(lo, before[r])
            sel = sel[ids[sel] != own[r]][-self.n_last:]
            sel = sel[t[r] - lt[sel] <= self.window_s]
            n = len(sel)
            if n:
                out[r, :n_dir] = np.bincount(didx[sel], minlength=n_dir) / n
                out[r, n_dir:n_dir + n_cl] = np.bincount(cidx[sel], minlength=n_cl) / n
                out[r, -1] = t[r] - lt[sel[-1]]
            else:
                out[r, -1] = self.window_s
            out[r, -2] = n / self.n_last
        return pd.DataFrame(out, columns=list(self.feature_names))

    def to_dict(self) -> dict:
        return {"n_last": self.n_last, "window_s": self.window_s, "cluster_keys": list(self.cluster_keys),
                "directions": dict(self.directions)}

    @classmethod
    def from_dict(cls, d: dict) -> RunwayInUse:
        return cls(int(d["n_last"]), float(d["window_s"]), tuple(d["cluster_keys"]), dict(d["directions"]))
