"""The cluster map (paper Figure 1): every trajectory in lon/lat coloured by cluster, medoids bold."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402


def cluster_map_png(
    points: pd.DataFrame,
    clusters: pd.DataFrame,
    *,
    title: str,
    bbox: tuple[float, float, float, float] | None = None,
    max_tracks_per_cluster: int = 300,
    names: dict[str, str] | None = None,
) -> bytes:
    """PNG bytes; ``clusters`` has ``flight_id, cluster_key, is_medoid``; ``bbox`` = lon/lat min/max;
    ``names`` (cluster key → description) label the legend."""
    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=110)
    colours = plt.get_cmap("tab10")
    keys = sorted(clusters["cluster_key"].unique(), key=lambda k: int(k.rsplit("-c", 1)[1]))
    tracks = dict(tuple(points[["flight_id", "lon_deg", "lat_deg"]].groupby("flight_id", sort=False)))
    for i, key in enumerate(keys):
        members = clusters[clusters["cluster_key"] == key]
        colour = colours(i % 10)
        for fid in members["flight_id"].iloc[:max_tracks_per_cluster]:
            t = tracks[fid]
            ax.plot(t["lon_deg"], t["lat_deg"], color=colour, lw=0.4, alpha=0.35)
        for fid in members.loc[members["is_medoid"], "flight_id"]:
            t = tracks[fid]
            ax.plot(t["lon_deg"], t["lat_deg"], color=colour, lw=2.2, label=f"{key} (n={len(members)})" + (f": {names[key]}" if names and key in names else ""))
    if bbox is not None:
        lon_min, lon_max, lat_min, lat_max = bbox
        ax.plot([lon_min, lon_max], [lat_max, lat_min], "o", color="red", ms=5, label="bounding box")
    ax.set_xlabel("longitude [°]")
    ax.set_ylabel("latitude [°]")
    ax.set_title(title)
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def map_flight_ids(clusters: pd.DataFrame, max_tracks_per_cluster: int = 300) -> list[str]:
    """The flights :func:`cluster_map_png` draws (the first members of each cluster and the medoids), so that
    only their points need reading for a large route."""
    first = clusters.groupby("cluster_key", sort=False).head(max_tracks_per_cluster)["flight_id"]
    medoids = clusters.loc[clusters["is_medoid"], "flight_id"]
    return sorted(set(first) | set(medoids))
