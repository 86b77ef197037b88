"""Feed profiles: the same truth and flight plans delivered as other real feeds than the default one.

The default feed (``surveillance.observe``: OpenSky state vectors, 30 % 1 Hz ADS-B, the rest 4–12 s radar) is
always drawn first, from its own stream, so its spans (truncations), parked transponders and post-landing taxi
are those of the default world. A profile then re-delivers the flights from the truth or transforms the default
rows, drawing only from ``rng_for(seed, "feed:<profile>")``:

* ``tracking_export`` (``export.py``): a flight-tracking website's export, ``traffic`` layout, 20–60 s with
  irregular intervals, jittered timestamps, the landing's last point up to one sample before touchdown and the
  ground rows minutes later;
* ``adsb_noisy`` (``adsb.py``): every flight 1 Hz ADS-B with isolated position jumps, time-shifted stretches and
  more altitude spikes;
* ``merged`` (``merged.py``): a second receiver's copies merged in, rows in arrival order, split across files.

Each flight's truth row records what was injected (``FEED_STATS``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.synth.kinematics import Truth
from pipeline.synth.plans import FlightMeta
from pipeline.synth.spec import WorldSpec, rng_for

FEED_STATS = dict(feed="", feed_interval_s=np.nan, n_jittered=0, jitter_max_s=0.0, last_airborne_to_touchdown_s=np.nan,
                  n_jumps=0, shifted_s=0.0, shift_s=0.0, n_copies=0, n_near_copies=0, n_files=0)
"""Per-flight truth columns of a non-default feed (their neutral values): the sampling interval (s), jittered
timestamps and the largest jitter (s), the last airborne point's lead on touchdown (s), position jumps, the
time-shifted stretch (its length and the shift, s), the second receiver's identical and near-identical copies and
the number of files holding the flight's rows."""


@dataclass
class Delivery:
    """The rows of a non-default feed and what the truth tables say about them."""

    cols: dict[str, np.ndarray]
    """Every row (flights, taxi, parked), ``surveillance.COLUMNS``."""
    stats: list[dict]
    """Per flight, the default's stats updated with this feed's rows and defects (``FEED_STATS`` keys)."""
    ground_rows: list[dict]
    """Truth rows of the taxi and parked segments as delivered."""
    arrival_s: np.ndarray | None = None
    """``merged``: when each row reached the merged feed (files hold rows in this order); otherwise None."""


def flight_offsets(stats: list[dict]) -> np.ndarray:
    """Start row of each flight's block in the observed columns (flights are concatenated in ``metas`` order)."""
    return np.r_[0, np.cumsum([st["n_rows"] for st in stats])].astype(np.int64)


def deliver_feed(spec: WorldSpec, truth: Truth, metas: list[FlightMeta], prev_callsign: dict[str, str | None],
                 landing_time_s: np.ndarray, cols: dict[str, np.ndarray], stats: list[dict],
                 taxi: tuple[list[dict], list[dict]], parked: tuple[list[dict], list[dict]]) -> Delivery:
    """The default observation (``cols``, ``stats``; taxi and parked blocks with their truth rows) re-delivered
    as ``spec.feed``."""
    from pipeline.synth.feeds import adsb, export, merged

    rng = rng_for(spec.seed, f"feed:{spec.feed}")
    stats = [{**st, **FEED_STATS, "feed": spec.feed} for st in stats]
    if spec.feed == "tracking_export":
        out = export.tracking_export(rng, truth, metas, landing_time_s, stats, taxi, parked, spec.end_s)
    elif spec.feed == "adsb_noisy":
        out = adsb.adsb_noisy(rng, truth, metas, prev_callsign, landing_time_s, stats, taxi, parked)
    elif spec.feed == "merged":
        out = merged.merged(rng, cols, stats, taxi, parked, spec.end_s)
    else:
        raise ValueError(f"no feed profile {spec.feed!r}")
    out.ground_rows = [{**{k: v for k, v in FEED_STATS.items()}, "feed": spec.feed, **r} for r in out.ground_rows]
    return out
