"""Score the ingest's flight selection against a synthetic world's truth (``truth/flights.parquet``).

Each segmented flight (a row of the ``flights`` summary) is matched to the truth row of the same aircraft
whose time span overlaps it most (flights, parked transponders and taxi segments all have a truth row), so a
test or a benchmark can say how many complete landings were kept per runway configuration and whether any
segment that is not a complete flight was kept.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

MATCH_SLACK_S = 60.0
"""A segment and a truth row overlap when their spans, widened by this, intersect."""


def match_truth(summary: pd.DataFrame, truth: pd.DataFrame) -> pd.Series:
    """Truth ``flight_id`` of each summary row (index aligned; NaN when no truth row overlaps)."""
    s = summary[["icao24", "t_first_s", "t_last_s"]].reset_index(names="_row")
    t = truth[["flight_id", "icao24", "first_time_s", "last_time_s"]]
    m = s.merge(t, on="icao24")
    lo = np.maximum(m["t_first_s"], m["first_time_s"] - MATCH_SLACK_S)
    hi = np.minimum(m["t_last_s"], m["last_time_s"] + MATCH_SLACK_S)
    m["overlap"] = hi - lo
    m = m[m["overlap"] >= 0].sort_values(["_row", "overlap"], ascending=[True, False]).drop_duplicates("_row")
    out = pd.Series(np.nan, index=summary.index, dtype=object)
    out.iloc[m["_row"].to_numpy()] = m["flight_id"].to_numpy()
    return out


def selection_scores(summary: pd.DataFrame, truth: pd.DataFrame) -> dict:
    """Landings kept per configuration/runway, wrongly kept segments and the drops by reason.

    Returns ``per_runway`` (DataFrame: config, runway, complete, kept, kept_share, and the distance of the
    kept flights' last points to the reference point: min/median/max km), ``wrongly_kept`` (summary rows
    kept although their truth is not a complete flight, or unmatched), ``reasons`` (status counts of the
    segments by truth kind) and ``truth_id`` (the match).
    """
    truth_id = match_truth(summary, truth)
    tr = truth.set_index("flight_id")
    kind = truth_id.map(tr["kind"]).fillna("unmatched")
    complete = truth_id.map(tr["is_complete"]).astype("boolean").fillna(False).astype(bool)
    kept = summary["status"] == "kept"
    bad = kept & ~complete
    wrongly = summary[bad].assign(truth_id=truth_id[bad], truth_kind=kind[bad])
    kept_ids = set(truth_id[kept].dropna())
    comp = truth[truth["is_complete"]].copy()
    comp["kept"] = comp["flight_id"].isin(kept_ids)
    last_km = pd.Series(summary.loc[kept, "last_dist_to_arp_m"].to_numpy() / 1000.0,
                        index=truth_id[kept].to_numpy())
    comp["last_km"] = comp["flight_id"].map(last_km.groupby(level=0).first())
    per = comp.groupby(["config", "runway"]).agg(
        complete=("flight_id", "size"), kept=("kept", "sum"), last_km_min=("last_km", "min"),
        last_km_median=("last_km", "median"), last_km_max=("last_km", "max")).reset_index()
    per["kept_share"] = per["kept"] / per["complete"]
    reasons = pd.crosstab(kind.rename("truth_kind"), summary["status"])
    return dict(per_runway=per, wrongly_kept=wrongly, reasons=reasons, truth_id=truth_id)
