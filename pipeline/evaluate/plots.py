"""Figures of the evaluation report (PNG bytes): the paper's box plots (§5.2, Table 3 of figures),
the cluster map (Figure 1) and sample predicted-vs-actual maps with the spread of the runs."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

RMSE_MEASURES = (("Long", "rmse_lon_m"), ("Lat", "rmse_lat_m"), ("Alt", "rmse_alt_m"), ("3D", "rmse_3d_m"))
TRACK_MEASURES = (("ATE", "ate_mean_m"), ("CTE", "cte_mean_m"), ("V", "ve_mean_m"))
_COLOURS = ("tab:orange", "tab:blue", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:gray")


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _grouped_boxes(ax, metrics: pd.DataFrame, measures, settings) -> None:
    width = 0.8 / max(len(settings), 1)
    for si, setting in enumerate(settings):
        sub = metrics[metrics["setting"] == setting]
        data = [sub[col].dropna().to_numpy() for _, col in measures]
        pos = np.arange(len(measures)) + (si - (len(settings) - 1) / 2) * width
        keep = [k for k, d in enumerate(data) if len(d)]
        if not keep:
            continue
        colour = _COLOURS[si % len(_COLOURS)]
        bp = ax.boxplot(
            [data[k] for k in keep], positions=pos[keep], widths=width * 0.9, whis=1.5,
            patch_artist=True, flierprops={"marker": "D", "markersize": 3, "markerfacecolor": colour},
        )
        for box in bp["boxes"]:
            box.set_facecolor(colour)
            box.set_alpha(0.55)
        for k, med in zip(keep, bp["medians"], strict=True):
            y = float(np.median(data[k]))
            ax.annotate(f"{y:.0f}", (pos[k], y), fontsize=6, ha="center", va="bottom")
            med.set_color("black")
        ax.plot([], [], color=colour, lw=6, alpha=0.55, label=setting)
    ax.set_xticks(np.arange(len(measures)))
    ax.set_xticklabels([name for name, _ in measures])
    ax.axhline(0.0, color="0.7", lw=0.5)
    ax.legend(fontsize=7)


def box_plots_png(metrics: pd.DataFrame, m: float, settings: tuple[str, ...]) -> bytes:
    """One row of the paper's box-plot table: RMSE (left) and signed track errors (right), metres, at M=m.
    Boxes: quartiles; whiskers 1.5 IQR; diamonds: outliers; numbers: medians."""
    sub = metrics[np.isclose(metrics["M"], m)]
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 3.6))
    _grouped_boxes(left, sub, RMSE_MEASURES, settings)
    left.set_title(f"RMSE (m), M = {m:g}")
    _grouped_boxes(right, sub, TRACK_MEASURES, settings)
    right.set_title(f"Track errors, signed per-run means (m), M = {m:g}")
    return _png(fig)


def settings_comparison_png(metrics: pd.DataFrame, measure: str, settings: tuple[str, ...], label: str | None = None,
                            log_scale: bool = False) -> bytes:
    """One measure for every setting (baselines included), grouped by M; ``label`` names the measure on the axis
    and in the title, ``log_scale`` draws the axis logarithmic (settings kilometres apart stay readable)."""
    ms = sorted(metrics["M"].unique())
    fig, ax = plt.subplots(figsize=(11, 3.6))
    width = 0.8 / max(len(settings), 1)
    for si, setting in enumerate(settings):
        data = [metrics[(metrics["setting"] == setting) & np.isclose(metrics["M"], m)][measure].dropna().to_numpy() for m in ms]
        keep = [k for k, d in enumerate(data) if len(d)]
        if not keep:
            continue
        pos = np.arange(len(ms)) + (si - (len(settings) - 1) / 2) * width
        colour = _COLOURS[si % len(_COLOURS)]
        bp = ax.boxplot([data[k] for k in keep], positions=pos[keep], widths=width * 0.9, patch_artist=True,
                        flierprops={"marker": "D", "markersize": 2})
        for box in bp["boxes"]:
            box.set_facecolor(colour)
            box.set_alpha(0.55)
        ax.plot([], [], color=colour, lw=6, alpha=0.55, label=setting)
    ax.set_xticks(np.arange(len(ms)))
    ax.set_xticklabels([f"M = {m:g}" for m in ms])
    name = label or measure
    if log_scale:
        ax.set_yscale("log")
    ax.set_ylabel(f"{name} (log scale)" if log_scale else name)
    ax.set_title(f"{name} per setting")
    ax.legend(fontsize=7, ncol=3)
    return _png(fig)


def cluster_map_png(trajectories: pd.DataFrame, clusters: pd.DataFrame, bbox=None) -> bytes:
    """Training trajectories coloured by cluster, medoids drawn bold (the paper's Figure 1)."""
    merged = trajectories.merge(clusters[["flight_id", "cluster_key", "is_medoid"]], on="flight_id")
    keys = sorted(merged["cluster_key"].unique())
    fig, ax = plt.subplots(figsize=(8, 5))
    for ci, key in enumerate(keys):
        colour = _COLOURS[ci % len(_COLOURS)]
        sub = merged[merged["cluster_key"] == key]
        for _fid, f in sub.groupby("flight_id", sort=False):
            medoid = bool(f["is_medoid"].iloc[0])
            ax.plot(f["lon_deg"], f["lat_deg"], color="black" if medoid else colour,
                    lw=2.0 if medoid else 0.4, alpha=1.0 if medoid else 0.35, zorder=3 if medoid else 1)
        ax.plot([], [], color=colour, lw=2, label=f"{key} ({sub['flight_id'].nunique()} flights)")
    ax.plot([], [], color="black", lw=2, label="medoids")
    if bbox is not None:
        ax.plot([bbox.lon_min, bbox.lon_max, bbox.lon_max, bbox.lon_min, bbox.lon_min],
                [bbox.lat_min, bbox.lat_min, bbox.lat_max, bbox.lat_max, bbox.lat_min], "r--", lw=0.8)
    ax.set_xlabel("longitude (°)")
    ax.set_ylabel("latitude (°)")
    ax.set_title("Trajectory clusters")
    ax.legend(fontsize=7)
    return _png(fig)


def sample_map_png(actual: pd.DataFrame, runs: pd.DataFrame, title: str) -> bytes:
    """Actual track (black), each stochastic run (thin), the per-step median and the 10–90 % altitude band.

    ``actual``: lon_deg, lat_deg, alt_m, time_s; ``runs``: run, step, time_s, lon_deg, lat_deg, alt_m.
    """
    fig, (ax, az) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [1.4, 1]})
    for _, r in runs.groupby("run"):
        ax.plot(r["lon_deg"], r["lat_deg"], color="tab:blue", lw=0.5, alpha=0.4)
        az.plot((r["time_s"] - actual["time_s"].iloc[0]) / 60, r["alt_m"], color="tab:blue", lw=0.5, alpha=0.3)
    med = runs.groupby("step")[["lon_deg", "lat_deg", "alt_m", "time_s"]].median()
    q = runs.groupby("step")["alt_m"].quantile([0.1, 0.9]).unstack()
    ax.plot(med["lon_deg"], med["lat_deg"], color="tab:orange", lw=1.5, label="median of runs")
    ax.plot(actual["lon_deg"], actual["lat_deg"], color="black", lw=1.5, label="actual")
    t_min = (med["time_s"] - actual["time_s"].iloc[0]) / 60
    az.fill_between(t_min, q[0.1], q[0.9], color="tab:orange", alpha=0.3, label="10–90 % of runs")
    az.plot((actual["time_s"] - actual["time_s"].iloc[0]) / 60, actual["alt_m"], color="black", lw=1.5, label="actual")
    ax.set_xlabel("longitude (°)")
    ax.set_ylabel("latitude (°)")
    ax.legend(fontsize=7)
    az.set_xlabel("minutes from the start state")
    az.set_ylabel("altitude (m)")
    az.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    return _png(fig)


def calibration_png(table: pd.DataFrame, levels: list[float]) -> bytes:
    """Observed vs nominal coverage of the central intervals (lateral corridor, altitude band, ETA), one line
    per setting with an ensemble, pooled over M (``tables.probabilistic_table`` rows, equal weight per M).
    On the diagonal the intervals are calibrated; below it they are too narrow (overconfident)."""
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), sharey=True)
    flat = table.reset_index()
    for ax, (kind, title) in zip(axes, (("lateral", "lateral corridor"), ("alt", "altitude band"),
                                        ("eta", "ETA interval")), strict=True):
        ax.plot([0, 1], [0, 1], color="0.6", lw=0.8, ls="--", label="calibrated")
        cols = [f"{kind}_cover_{f'{100 * q:g}'.replace('.', '_')}" for q in levels]
        for si, (setting, g) in enumerate(flat.groupby("setting", sort=True)):
            y = g[cols].mean(axis=0).to_numpy(dtype=float)
            if not np.isfinite(y).any():
                continue
            ax.plot(levels, y, marker="o", color=_COLOURS[si % len(_COLOURS)], label=setting)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_xlabel("nominal level")
        ax.set_title(f"Coverage: {title}")
    axes[0].set_ylabel("fraction covered by the actual flight")
    axes[0].legend(fontsize=7)
    return _png(fig)
