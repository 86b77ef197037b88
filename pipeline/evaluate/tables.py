"""Aggregate per-run metrics into the paper's Tables 1–2 (with the paper's numbers beside ours).

Every cell is the mean over all (test flight, run) experiments of a setting and M, as in §5.2.
Table 2 shows signed means of ATE/CTE/V (the paper's convention) and the mean absolute ETA error;
the extended table adds mean absolute values, the signed ETA error and the reach rate for every setting.
"""

from __future__ import annotations

import html

import numpy as np
import pandas as pd

from pipeline.evaluate.config import MULT_POLICIES, ONE_POLICY
from pipeline.evaluate.paper import PAPER_TABLE1_RMSE_M, PAPER_TABLE2_TRACK

TABLE1_COLUMNS = (("Long", "rmse_lon_m"), ("Lat", "rmse_lat_m"), ("Alt", "rmse_alt_m"), ("3D", "rmse_3d_m"))
TABLE2_COLUMNS = (("ATE", "ate_mean_m"), ("CTE", "cte_mean_m"), ("V", "ve_mean_m"), ("ETA", "eta_abs_error_s"))
EXTENDED_COLUMNS = (
    "rmse_3d_m", "ate_abs_mean_m", "cte_abs_mean_m", "ve_abs_mean_m", "eta_error_s", "eta_abs_error_s",
    "reached", "dtw_mean_m",
)
PAPER_SETTINGS = (ONE_POLICY, MULT_POLICIES)


def summarise(metrics: pd.DataFrame) -> pd.DataFrame:
    """Mean of every measure per (setting, M), plus the number of experiments and flights."""
    if metrics.empty:
        raise ValueError("summarise: no prediction metrics to aggregate")
    value_cols = [c for c in metrics.columns if c.endswith(("_m", "_s")) or c == "reached"]
    g = metrics.assign(reached=metrics["reached"].astype(float)).groupby(["setting", "M"], sort=True)
    out = g[value_cols].mean()
    out["n_experiments"] = g.size()
    out["n_flights"] = g["flight_id"].nunique()
    return out.reset_index()


def _cell(value: float, ndigits: int) -> str:
    if value is None or not np.isfinite(value):
        return "—"
    return f"{value:.{ndigits}f}" if ndigits else f"{value:.0f}"


def paper_table(summary: pd.DataFrame, which: int) -> pd.DataFrame:
    """Table 1 (which=1) or 2 in the paper's layout: rows (M, source ∈ ours/paper), columns (setting, measure)."""
    columns = TABLE1_COLUMNS if which == 1 else TABLE2_COLUMNS
    paper = PAPER_TABLE1_RMSE_M if which == 1 else PAPER_TABLE2_TRACK
    ms = sorted(set(summary["M"]) | {m for s in paper.values() for m in s})
    rows, index = [], []
    for m in ms:
        for source in ("ours", "paper"):
            row = []
            for setting in PAPER_SETTINGS:
                for k, (_, col) in enumerate(columns):
                    if source == "paper":
                        row.append(paper.get(setting, {}).get(m, (np.nan,) * 4)[k])
                    else:
                        hit = summary[(summary["setting"] == setting) & np.isclose(summary["M"], m)]
                        row.append(float(hit[col].iloc[0]) if len(hit) else np.nan)
            rows.append(row)
            index.append((m, source))
    cols = pd.MultiIndex.from_tuples([(s, name) for s in PAPER_SETTINGS for name, _ in columns])
    return pd.DataFrame(rows, index=pd.MultiIndex.from_tuples(index, names=["M", "source"]), columns=cols)


def extended_table(summary: pd.DataFrame) -> pd.DataFrame:
    """Every setting (baselines included) × M: the measures of EXTENDED_COLUMNS and the experiment count."""
    cols = [c for c in EXTENDED_COLUMNS if c in summary.columns] + ["n_experiments"]
    return summary.set_index(["setting", "M"])[cols]


def _digits(measure: str) -> int:
    return 2 if measure == "ETA" else (1 if measure in ("ATE", "CTE", "V") else 0)


def table_markdown(table: pd.DataFrame, title: str) -> str:
    """A paper table as GitHub Markdown (the setting groups become a header prefix)."""
    head = ["M", ""] + [f"{s} {m}" for s, m in table.columns]
    lines = [f"**{title}**", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (m, source), row in table.iterrows():
        cells = [_cell(v, _digits(name)) for (_, name), v in zip(table.columns, row, strict=True)]
        label = f"**{_fmt_m(m)}**" if source == "ours" else ""
        lines.append("| " + " | ".join([label, source] + cells) + " |")
    return "\n".join(lines) + "\n"


def _fmt_m(m: float) -> str:
    return f"{m:g}"


def table_html(table: pd.DataFrame, title: str) -> str:
    """A paper table as HTML with the paper's two-level header (setting spanning its four measures)."""
    settings = list(dict.fromkeys(s for s, _ in table.columns))
    out = [f"<table class='paper'><caption>{html.escape(title)}</caption><thead><tr><th></th><th></th>"]
    for s in settings:
        span = sum(1 for c in table.columns if c[0] == s)
        out.append(f"<th colspan='{span}'>{html.escape(s)}</th>")
    out.append("</tr><tr><th>M</th><th></th>")
    out += [f"<th>{html.escape(m)}</th>" for _, m in table.columns]
    out.append("</tr></thead><tbody>")
    for (m, source), row in table.iterrows():
        cls = "ours" if source == "ours" else "paper"
        label = f"<th rowspan='2'>{_fmt_m(m)}</th>" if source == "ours" else ""
        cells = "".join(f"<td>{_cell(v, _digits(name))}</td>" for (_, name), v in zip(table.columns, row, strict=True))
        out.append(f"<tr class='{cls}'>{label}<td>{source}</td>{cells}</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def frame_markdown(df: pd.DataFrame, ndigits: int = 1) -> str:
    """Any flat summary frame as Markdown (index columns included)."""
    flat = df.reset_index()
    lines = ["| " + " | ".join(map(str, flat.columns)) + " |", "|" + "---|" * len(flat.columns)]
    for _, row in flat.iterrows():
        cells = [_fmt_m(v) if name == "M" else f"{v:.{ndigits}f}" if isinstance(v, float) else str(v)
                 for name, v in row.items()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def by_true_cluster(metrics: pd.DataFrame, column: str = "rmse_3d_m") -> pd.DataFrame:
    """Mean ``column`` per (true cluster, M) × setting, with the number of test flights per true cluster.

    Shows which behavioural mode carries a difference between settings (e.g. MultPolicies winning on one
    cluster and losing on another)."""
    if "true_cluster" not in metrics.columns:
        raise ValueError("by_true_cluster: metrics have no true_cluster column")
    g = metrics.groupby(["true_cluster", "M", "setting"], sort=True, observed=True)[column].mean().unstack("setting")
    g.columns = [str(c) for c in g.columns]
    flights = metrics.groupby(["true_cluster", "M"], observed=True)["flight_id"].nunique()
    g.insert(0, "n_flights", flights.reindex(g.index).astype(int))
    return g


PROBABILISTIC_EXTRA = ("energy_score_m", "fair_energy_score_m", "corridor_width_m", "alt_band_width_m", "eta_width_s")


def coverage_levels_of(ensemble: pd.DataFrame) -> list[float]:
    """The nominal levels whose coverage ``ensemble`` holds (from its ``lateral_cover_Q`` columns)."""
    names = [c.removeprefix("lateral_cover_") for c in ensemble.columns if c.startswith("lateral_cover_")]
    return sorted(float(n.replace("_", ".")) / 100.0 for n in names)


def probabilistic_table(ensemble: pd.DataFrame) -> pd.DataFrame:
    """Per setting × M: the mean over starts of every coverage (a fraction of points / of starts for the ETA),
    the energy score and the sharpness widths, and the number of starts."""
    if ensemble.empty:
        raise ValueError("probabilistic_table: no ensemble scores to aggregate")
    cover = [c for c in ensemble.columns if "_cover_" in c]
    cols = cover + [c for c in PROBABILISTIC_EXTRA if c in ensemble.columns]
    e = ensemble.assign(M=ensemble["M"].astype(float), setting=ensemble["setting"].astype(str))
    g = e.groupby(["setting", "M"], sort=True)
    out = g[cols].mean()
    out["n_starts"] = g.size()
    return out
