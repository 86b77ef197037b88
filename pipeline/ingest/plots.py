"""PNG map of a month's trajectories, for the asset's metadata in the UI."""

from __future__ import annotations

import io

import numpy as np
import pandas as pd

from pipeline.config import RouteConfig


def trajectories_map_png(traj: pd.DataFrame, routes: list[RouteConfig], title: str, max_flights: int = 600) -> bytes:
    """Lon/lat plot of (at most ``max_flights``) trajectories with each route's box and airports."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=80)
    ids = traj["flight_id"].drop_duplicates().to_numpy()[:max_flights]
    sub = traj[traj["flight_id"].isin(ids)]
    # One polyline call: NaN rows separate flights.
    lon = sub["lon_deg"].to_numpy()
    lat = sub["lat_deg"].to_numpy()
    brk = np.flatnonzero(sub["flight_id"].to_numpy()[1:] != sub["flight_id"].to_numpy()[:-1]) + 1
    ax.plot(np.insert(lon, brk, np.nan), np.insert(lat, brk, np.nan), lw=0.4, alpha=0.5, color="tab:blue")
    for r in routes:
        b = r.bbox
        ax.plot([b.lon_min, b.lon_max, b.lon_max, b.lon_min, b.lon_min],
                [b.lat_min, b.lat_min, b.lat_max, b.lat_max, b.lat_min], color="tab:red", lw=0.8)
        for ap in (r.origin, r.destination):
            if ap is not None:
                ax.plot(ap.lon_deg, ap.lat_deg, "k^", ms=5)
                ax.annotate(ap.icao, (ap.lon_deg, ap.lat_deg), fontsize=8)
    ax.set_xlabel("longitude (°)")
    ax.set_ylabel("latitude (°)")
    ax.set_title(f"{title}: {len(ids)} of {traj['flight_id'].nunique()} flights")
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()
