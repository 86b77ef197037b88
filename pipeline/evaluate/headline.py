"""The report's lead: one table of the forecast against its baselines per M, and the paired comparisons as
rows (comparison, M, both means, difference, 95 % interval, verdict) instead of sentences.

The forecast's line is the best-placed setting the evaluation ran, in the order of ``LINE_SETTINGS`` (the
consensus track ``pipeline.predict`` hands out, else a median track, else MultPolicies' runs); its spread is
the first of ``SPREAD_SETTINGS`` with ensemble scores. Coverage is that of the 10–90 % central interval."""

from __future__ import annotations

import html
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.evaluate import stats
from pipeline.evaluate.config import (
    ANALOGUE,
    CONSENSUS,
    CONSTANT_VELOCITY,
    MEDOID,
    MULT_POLICIES,
    MULT_POLICIES_FORECAST,
    MULT_POLICIES_FORECAST_MEDIAN,
    MULT_POLICIES_MEDIAN,
    MULTI_MODEL_FORECAST,
    ONE_POLICY,
)
from pipeline.evaluate.ensemble import level_name

LINE_SETTINGS = (CONSENSUS, MULT_POLICIES_FORECAST_MEDIAN, MULT_POLICIES_MEDIAN, MULT_POLICIES)
"""Candidates for the forecast's line, best first."""
SPREAD_SETTINGS = (MULTI_MODEL_FORECAST, MULT_POLICIES_FORECAST, MULT_POLICIES, ONE_POLICY)
"""Candidates for the forecast's spread (the runs whose intervals are scored), best first."""
BASELINE_SETTINGS = (MEDOID, ANALOGUE, CONSTANT_VELOCITY, MULT_POLICIES, ONE_POLICY)
"""What the forecast's line is set against: the model-free baselines, then the paper's two pipelines."""
COVER_LEVEL = 0.8
"""The central interval of the headline's coverage: 10–90 %."""
RMSE, ETA, COVER = "3-D RMSE (m)", "ETA error (s)", "10–90 % coverage"
COVER_KINDS = (("lateral", "lateral"), ("alt", "altitude"), ("eta", "ETA"))

SAME = "same predictions"
"""Verdict of a pair whose two settings made identical predictions on every flight (nothing to test)."""
VERDICT_WORDS = {stats.LOWER: "holds (a lower)", stats.HIGHER: "opposite (a higher)",
                 stats.TIE: "indistinguishable (interval spans 0)", SAME: "not testable: same predictions"}


@dataclass(frozen=True)
class Headline:
    """The lead table (index M; columns (group, name)) and the settings it was made of."""

    table: pd.DataFrame
    line: str
    spread: str | None
    baselines: tuple[str, ...]


def _cell(summary: pd.DataFrame, setting: str, m: float, col: str) -> float:
    hit = summary[(summary["setting"] == setting) & np.isclose(summary["M"], m)]
    return float(hit[col].iloc[0]) if len(hit) and col in hit else float("nan")


def _spread_of(probabilistic: pd.DataFrame | None, cover_col: str) -> str | None:
    if probabilistic is None or cover_col not in probabilistic.columns:
        return None
    flat = probabilistic.reset_index()
    for setting in SPREAD_SETTINGS:
        if np.isfinite(flat.loc[flat["setting"] == setting, cover_col].to_numpy(dtype=float)).any():
            return setting
    return None


def headline_table(summary: pd.DataFrame, probabilistic: pd.DataFrame | None = None) -> Headline:
    """Per M: the 3-D RMSE of the forecast's line and of each baseline present, the line's and the medoid's mean
    absolute ETA error, and the spread's 10–90 % coverage (lateral corridor, altitude band, ETA interval)."""
    if summary.empty:
        raise ValueError("headline_table: the summary has no rows")
    present = list(dict.fromkeys(summary["setting"]))
    line = next((s for s in LINE_SETTINGS if s in present), present[0])
    baselines = tuple(s for s in BASELINE_SETTINGS if s in present and s != line)
    eta_of = (line,) + ((MEDOID,) if MEDOID in baselines else ())
    spread = _spread_of(probabilistic, f"lateral_cover_{level_name(COVER_LEVEL)}")
    rows, ms = [], sorted(summary["M"].unique())
    columns = ([(RMSE, f"{line} (forecast)")] + [(RMSE, s) for s in baselines]
               + [(ETA, s) for s in eta_of])
    if spread is not None:
        columns += [(f"{COVER} ({spread})", label) for _, label in COVER_KINDS]
    flat = None if probabilistic is None else probabilistic.reset_index()
    for m in ms:
        row = [_cell(summary, s, m, "rmse_3d_m") for s in (line, *baselines)]
        row += [_cell(summary, s, m, "eta_abs_error_s") for s in eta_of]
        if spread is not None:
            hit = flat[(flat["setting"] == spread) & np.isclose(flat["M"].astype(float), m)]
            row += [float(hit[f"{kind}_cover_{level_name(COVER_LEVEL)}"].iloc[0]) if len(hit) else float("nan")
                    for kind, _ in COVER_KINDS]
        rows.append(row)
    table = pd.DataFrame(rows, index=pd.Index([float(m) for m in ms], name="M"),
                         columns=pd.MultiIndex.from_tuples(columns))
    return Headline(table, line, spread, baselines)


def _fmt(group: str, value: float) -> str:
    if not np.isfinite(value):
        return "—"
    return f"{100 * value:.0f} %" if group.startswith(COVER) else f"{value:,.0f}"


def _lowest_rmse(row: pd.Series) -> float:
    vals = row[[c for c in row.index if c[0] == RMSE]].to_numpy(dtype=float)
    return float(np.nanmin(vals)) if np.isfinite(vals).any() else float("nan")


def headline_markdown(h: Headline) -> str:
    """The lead table as Markdown: one column per (group, name), the lowest 3-D RMSE of each M in bold."""
    head = ["M"] + [f"{g}: {n}" for g, n in h.table.columns]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, row in h.table.iterrows():
        low = _lowest_rmse(row)
        cells = [f"**{_fmt(g, v)}**" if g == RMSE and v == low else _fmt(g, v) for (g, _), v in row.items()]
        lines.append("| " + " | ".join([f"{m:g}"] + cells) + " |")
    return "\n".join(lines) + "\n"


def headline_html(h: Headline, caption: str) -> str:
    """The lead table as HTML with a two-level header (group spanning its columns)."""
    groups = list(dict.fromkeys(g for g, _ in h.table.columns))
    out = [f"<table class='headline'><caption>{html.escape(caption)}</caption><thead><tr><th></th>"]
    out += [f"<th colspan='{sum(1 for c in h.table.columns if c[0] == g)}'>{html.escape(g)}</th>" for g in groups]
    out.append("</tr><tr><th>M</th>")
    out += [f"<th>{html.escape(n)}</th>" for _, n in h.table.columns]
    out.append("</tr></thead><tbody>")
    for m, row in h.table.iterrows():
        low = _lowest_rmse(row)
        cells = "".join(f"<td><b>{_fmt(g, v)}</b></td>" if g == RMSE and v == low else f"<td>{_fmt(g, v)}</td>"
                        for (g, _), v in row.items())
        out.append(f"<tr><th>{m:g}</th>{cells}</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def comparison_rows(comparisons: pd.DataFrame, claims: dict[tuple[str, str], str]) -> pd.DataFrame:
    """``stats.comparison_table`` with the claim of each pair in front (``claims``; "a vs b" where none) and
    the verdict ``SAME`` where the two settings made the same predictions for every flight (difference and
    interval exactly 0)."""
    out = comparisons.copy()
    out.insert(0, "comparison", [claims.get((a, b), f"{a} vs {b}") for a, b in zip(out["a"], out["b"], strict=True)])
    same = (out["diff_a_minus_b"] == 0.0) & (out["ci95_low"] == 0.0) & (out["ci95_high"] == 0.0)
    out.loc[same, "verdict"] = SAME
    return out


def _signed(value: float) -> str:
    """Signed metres or seconds to the unit, without a "-0"."""
    return f"{round(value) + 0:+,.0f}"


def _rows_of(table: pd.DataFrame) -> list[list[str]]:
    rows, previous = [], None
    for r in table.itertuples(index=False):
        first = r.comparison != previous
        previous = r.comparison
        rows.append([r.comparison if first else "", f"{r.M:g}", f"{r.a} / {r.b}" if first else "",
                     f"{r.mean_a:,.0f} / {r.mean_b:,.0f}", _signed(r.diff_a_minus_b),
                     f"[{_signed(r.ci95_low)}, {_signed(r.ci95_high)}]", VERDICT_WORDS.get(r.verdict, r.verdict),
                     str(r.n_flights)])
    return rows


def _header(unit: str) -> list[str]:
    return ["comparison", "M", "a / b", f"mean a / b ({unit})", f"difference a − b ({unit})", "95 % CI",
            "verdict", "flights"]


def comparisons_markdown(table: pd.DataFrame, unit: str = "m") -> str:
    """The paired comparisons as Markdown rows, the claim and the pair named on each pair's first row."""
    head = _header(unit)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(cells) + " |" for cells in _rows_of(table)]
    return "\n".join(lines) + "\n"


def comparisons_html(table: pd.DataFrame, unit: str = "m") -> str:
    """The same rows as an HTML table."""
    out = ["<table class='comparisons'><thead><tr>"] + [f"<th>{html.escape(h)}</th>" for h in _header(unit)]
    out.append("</tr></thead><tbody>")
    for cells in _rows_of(table):
        out.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)
