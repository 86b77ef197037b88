"""The evaluation report (paper §5.2) as Markdown and HTML: it leads with one table of the forecast against its
baselines per M and one picture, then the paper's Tables 1–2 beside the paper's numbers and the paired
comparisons as rows; the full tables, probabilistic scores, plausibility counts, the forecast calibration (on
the calibration flights), box plots and maps follow."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.evaluate import classifier_table, headline, plots, stats, tables
from pipeline.evaluate.config import (
    ANALOGUE,
    CONSENSUS,
    CONSENSUS_PRIOR,
    CONSTANT_VELOCITY,
    MEDOID,
    MULT_POLICIES,
    MULT_POLICIES_BC,
    MULT_POLICIES_FORECAST,
    MULT_POLICIES_FORECAST_MEDIAN,
    MULT_POLICIES_MEAN,
    MULT_POLICIES_MEDIAN,
    MULT_POLICIES_TRUE_CLUSTER,
    MULTI_MODEL_FORECAST,
    MULTI_MODEL_FORECAST_PRIOR,
    ONE_POLICY,
    ONE_POLICY_BC,
    ONE_POLICY_FORECAST_MEDIAN,
    ONE_POLICY_MEAN,
    ONE_POLICY_MEDIAN,
)
from pipeline.evaluate.paper import PAPER_TABLE1_RMSE_M
from pipeline.evaluate.plausibility import ACTUAL_FLIGHTS, VIOLATIONS, summarise_plausibility
from pipeline.warehouse import write_bytes, write_text

DEFINITIONS_MD = """\
Definitions in full: docs/evaluation.md. Each predicted point after the start state is matched to a point of the
actual trajectory after the same start state by DTW (3-D distance in metres, unconstrained). RMSE Long/Lat
are the east/north offsets in metres, Alt the altitude offset, 3D the 3-D distance; each is an RMSE over
one run's points, then averaged over runs. ATE/CTE (Gong & McNally 2004, geodesic, relative to the
predicted course): ATE > 0 = prediction ahead, CTE > 0 = prediction right of the actual point; V > 0 =
prediction above. Table 2 shows the signed per-run means averaged over runs, like the paper; ETA is the
mean absolute error of (start time + Δt × predicted points) against the actual arrival, in seconds.
Probabilistic scores compare the runs of a start with the actual flight step by step in time: coverage is the
fraction of actual points inside the runs' central interval (cross-track offset about the median track,
altitude; for the ETA the fraction of flights), the energy score (m, lower is better) is a proper score of the
runs as a distribution and equals the 3-D distance for a single run, sharpness is the mean 10–90 % width.
Plausibility counts predicted points below the ground floor anywhere along the route (an aerodrome's field
elevation near it, sea level elsewhere: there is no terrain model) and steps beyond an airliner's ground
speed, vertical rate or turn rate.
"""


@dataclass
class EvaluationReport:
    markdown: str
    html: str
    images: dict[str, bytes] = field(default_factory=dict)
    summary: pd.DataFrame | None = None
    table1: pd.DataFrame | None = None
    table2: pd.DataFrame | None = None
    findings: list[str] = field(default_factory=list)
    comparisons: pd.DataFrame | None = None
    """Paired-bootstrap comparisons (``stats.comparison_table``) behind the findings."""
    by_cluster: pd.DataFrame | None = None
    probabilistic: pd.DataFrame | None = None
    """``tables.probabilistic_table`` of the ensemble scores (None without them)."""
    plausibility: pd.DataFrame | None = None
    """``plausibility.summarise_plausibility`` of the per-run counts (None without them)."""
    energy_comparisons: pd.DataFrame | None = None
    """Paired-bootstrap comparisons of the energy score (``COMPARISONS``' pairs)."""
    headline: headline.Headline | None = None
    """The lead table: the forecast's line against its baselines per M, with the spread's coverage."""

    def _headline_flat(self) -> pd.DataFrame:
        flat = self.headline.table.copy()
        flat.columns = [f"{group}: {name}" for group, name in flat.columns]
        return flat.reset_index()

    def write(self, out_dir: str | Path) -> Path:
        """Write report.md, report.html (self-contained) and the PNGs; return the HTML path."""
        out = Path(out_dir)
        for name, png in self.images.items():
            write_bytes(out / name, png)
        write_text(out / "report.md", self.markdown)
        for name, table in (("summary.csv", self.summary), ("comparisons.csv", self.comparisons),
                            ("by_true_cluster.csv", None if self.by_cluster is None else self.by_cluster.reset_index()),
                            ("probabilistic.csv", None if self.probabilistic is None else self.probabilistic.reset_index()),
                            ("plausibility.csv", self.plausibility),
                            ("energy_comparisons.csv", self.energy_comparisons),
                            ("headline.csv", None if self.headline is None else self._headline_flat())):
            if table is not None:
                write_text(out / name, table.to_csv(index=False))
        return write_text(out / "report.html", self.html)


def _mean(summary: pd.DataFrame, setting: str, m: float, col: str) -> float:
    hit = summary[(summary["setting"] == setting) & np.isclose(summary["M"], m)]
    return float(hit[col].iloc[0]) if len(hit) else float("nan")


COMPARISONS: tuple[tuple[str, str, str], ...] = (
    (MULT_POLICIES, ONE_POLICY, "MultPolicies has a lower 3-D RMSE than OnePolicy"),
    (MULT_POLICIES, MULT_POLICIES_BC, "GAIL beats its BC warm start (cluster policies)"),
    (ONE_POLICY, ONE_POLICY_BC, "GAIL beats its BC warm start (one policy)"),
    (MULT_POLICIES_TRUE_CLUSTER, MULT_POLICIES, "Knowing the true cluster lowers the error"),
    (MULT_POLICIES, MEDOID, "MultPolicies beats the predicted cluster's medoid trajectory"),
    (MULT_POLICIES_MEAN, MULT_POLICIES, "Without the fixed exploration noise (mean action) MultPolicies' error is lower"),
    (MULT_POLICIES_MEAN, ONE_POLICY_MEAN, "With the mean action MultPolicies has a lower 3-D RMSE than OnePolicy"),
    (MULT_POLICIES_MEAN, MEDOID, "With the mean action MultPolicies beats the medoid"),
    (MULT_POLICIES_MEDIAN, ONE_POLICY_MEDIAN,
     "As median tracks of their runs (pipeline.predict's output) MultPolicies has a lower 3-D RMSE than OnePolicy"),
    (MULT_POLICIES_MEDIAN, MEDOID, "MultPolicies' median track beats the medoid"),
    (MULT_POLICIES, ANALOGUE, "MultPolicies beats the nearest-neighbour analogue"),
    (MULT_POLICIES_MEDIAN, ANALOGUE, "MultPolicies' median track beats the nearest-neighbour analogue"),
    (MULT_POLICIES_MEAN, ANALOGUE, "With the mean action MultPolicies beats the nearest-neighbour analogue"),
    (MULT_POLICIES_MEDIAN, CONSTANT_VELOCITY, "MultPolicies' median track beats constant-velocity extrapolation"),
    (ANALOGUE, MEDOID, "The nearest-neighbour analogue beats the medoid"),
    (MULT_POLICIES_FORECAST, MULT_POLICIES, "Sampled with the forecast's narrower noise MultPolicies' error is lower"),
    (MULT_POLICIES_FORECAST_MEDIAN, MEDOID, "The forecast's median track (MultPolicies) beats the medoid"),
    (ONE_POLICY_FORECAST_MEDIAN, MEDOID, "The forecast's median track (OnePolicy) beats the medoid"),
    (MULT_POLICIES_FORECAST_MEDIAN, ANALOGUE, "The forecast's median track (MultPolicies) beats the analogue"),
    (CONSENSUS, MEDOID, "The consensus track beats the medoid"),
    (CONSENSUS, ANALOGUE, "The consensus track beats the nearest-neighbour analogue"),
    (CONSENSUS, MULT_POLICIES_MEAN, "The consensus track beats MultPolicies' mean action"),
    (MULTI_MODEL_FORECAST, MULT_POLICIES,
     "The forecast's runs (both pipelines' pooled, the forecast's noise) have a lower error than MultPolicies'"),
    (CONSENSUS, CONSENSUS_PRIOR, "The consensus of the route's calibrated spec beats the prior spec's"),
    (MULTI_MODEL_FORECAST, MULTI_MODEL_FORECAST_PRIOR,
     "The runs of the route's calibrated spec have a lower error than the prior spec's"),
)
"""(a, b, claim): the claim is that a's 3-D RMSE is below b's; each is tested per M by a paired bootstrap."""


def calibration_sections(records: dict[str, dict]) -> list[tuple[str, pd.DataFrame, str]]:
    """(heading, table, text) per route of its forecast calibration: the spec's values against the prior's, and
    the ablation on the calibration flights."""
    from pipeline.forecast.spec import PRIOR_SPEC

    prior = PRIOR_SPEC.to_dict()
    out = []
    for route, rec in sorted(records.items()):
        spec = rec.get("spec", {})
        fields = [k for k in prior if k not in ("source", "fitted_on", "limits")]
        table = pd.DataFrame({"prior": [str(prior[k]) for k in fields],
                              "route's spec": [str(spec.get(k)) for k in fields]}, index=pd.Index(fields, name="constant"))
        notes = " ".join(rec.get("notes", []))
        text = (f"{route}: forecast spec {spec.get('source', '?')}, chosen on {spec.get('fitted_on', '?')}. "
                "Each constant was chosen on the calibration flights only (docs/forecast.md); the test flights "
                f"above only score it. {notes}").strip()
        out.append((f"Forecast calibration: {route}", table, text))
        ablation = pd.DataFrame(rec.get("ablation") or [])
        if len(ablation) and "rmse_3d_m" in ablation:
            cols = [c for c in ("switched_off", "rmse_3d_m", "eta_abs_error_s", "energy_score_m", "lateral_cover",
                                "alt_cover", "eta_cover", "note") if c in ablation]
            out.append((f"What each stage adds: {route} (calibration flights)", ablation[cols].set_index("switched_off"),
                        "The route's spec with each stage of the stack switched off in turn, on its calibration "
                        "flights: the consensus's 3-D RMSE (m) and |ETA error| (s), the pooled runs' fair energy score "
                        "(m) and 80 % coverage (lateral, altitude, ETA)."))
    return out


def paper_ratios(summary: pd.DataFrame) -> list[str]:
    """Our 3-D RMSE over the paper's Table 1 per M, for each of the paper's two pipelines."""
    out = []
    for setting in (ONE_POLICY, MULT_POLICIES):
        ratios = []
        for m in sorted(summary["M"].unique()):
            ours = _mean(summary, setting, m, "rmse_3d_m")
            paper = PAPER_TABLE1_RMSE_M.get(setting, {}).get(m)
            if paper is not None and np.isfinite(ours):
                ratios.append(f"M={m:g}: {ours / paper[3]:.2f}×")
        if ratios:
            out.append(f"{setting} 3-D RMSE relative to the paper's Table 1: {', '.join(ratios)} "
                       "(below 1 = lower error than the paper's, which are for LEBL→LEMD flights of April 2016: "
                       "another route, month or world compares only in scale).")
    return out


def findings(summary: pd.DataFrame) -> list[str]:
    """Plain statements the tables do not show at a glance: the settings whose runs did not all reach the
    destination. (Which setting wins is the paired comparisons' table, ``comparison_rows``.)"""
    reach = summary[["setting", "M", "reached"]]
    low = reach[reach["reached"] < 0.95]
    if not len(low):
        return []
    return ["Runs that did not reach the destination (their ETA counts the truncated length): "
            + ", ".join(f"{r.setting} M={r.M:g}: {100 * (1 - r.reached):.0f} %" for r in low.itertuples()) + "."]


def forecast_findings(probabilistic: pd.DataFrame | None, plausibility: pd.DataFrame | None) -> list[str]:
    """Statements on the calibration of the 10–90 % intervals and on implausible runs."""
    out = []
    if probabilistic is not None and "lateral_cover_80" in probabilistic.columns:
        flat = probabilistic.reset_index()
        for setting, g in flat.groupby("setting", sort=False):
            if not np.isfinite(g["lateral_cover_80"]).any():
                continue
            cells = ", ".join(f"M={r.M:g}: {100 * r.lateral_cover_80:.0f} %" for r in g.itertuples())
            out.append(f"{setting}'s 10–90 % lateral corridor holds this share of the actual points (nominal 80 %): "
                       f"{cells}.")
    if plausibility is not None:
        ref = plausibility[plausibility["setting"] == ACTUAL_FLIGHTS]
        if len(ref) and (ref["runs_violating"] > 0).any():
            out.append("The plausibility checks also flag the actual test flights' own points (row "
                       f"'{ACTUAL_FLIGHTS}'): read the settings' counts against that reference.")
        plausibility = plausibility[plausibility["setting"] != ACTUAL_FLIGHTS]
        bad = plausibility[plausibility["runs_violating"] > 0]
        if len(bad):
            out.append("Runs with at least one physically implausible point: " + ", ".join(
                f"{r.setting} M={r.M:g}: {100 * r.runs_violating:.0f} %" for r in bad.itertuples()) + ".")
        else:
            out.append("No run of any setting has a physically implausible point.")
    return out


def _img_md(name: str, alt: str) -> str:
    return f"![{alt}]({name})\n"


def _img_html(png: bytes, alt: str) -> str:
    return f"<img alt='{html.escape(alt)}' src='data:image/png;base64,{base64.b64encode(png).decode()}'/>"


def scope_line(n_flights: int, calibration: dict[str, dict] | None) -> str:
    """Which flights the numbers are on, and where the forecast's constants were chosen, per route."""
    text = (f"Every number below is on the {n_flights} test flights, held out from training, except in the "
            "sections headed 'calibration flights'.")
    specs = [(route, rec.get("spec", {})) for route, rec in sorted((calibration or {}).items())]
    if specs:
        text += " The forecast's constants were chosen on: " + "; ".join(
            f"{route}: {spec.get('fitted_on', '?')} ({spec.get('source', '?')} spec)" for route, spec in specs) + "."
    return text


HEADLINE_IMAGE = "headline_rmse_3d.png"


def _headline_caption(h: headline.Headline) -> str:
    cover = (f"; the share of the actual flight inside the 10–90 % interval of {h.spread}'s runs (nominal 80 %): "
             "lateral corridor and altitude band (share of points), ETA interval (share of flights)"
             if h.spread is not None else "")
    return (f"The forecast's line ({h.line}) against its baselines: 3-D RMSE (m, mean over the test flights' runs; "
            f"the lowest of each M in bold) and mean absolute ETA error (s){cover}.")


def build_report(
    metrics: pd.DataFrame,
    *,
    sample_maps: dict[str, bytes] | None = None,
    cluster_map: bytes | None = None,
    title: str = "Trajectory prediction: evaluation (paper §5.2)",
    notes: list[str] | None = None,
    ensemble: pd.DataFrame | None = None,
    plausibility_reference: pd.DataFrame | None = None,
    calibration: dict[str, dict] | None = None,
    classifier: pd.DataFrame | None = None,
    inputs: str | None = None,
) -> EvaluationReport:
    """Assemble the report from the per-run metrics (and optional pre-drawn maps and per-start ensemble scores,
    ``pipeline.evaluate.ensemble``). It leads with one table, the forecast against its baselines per M
    (``headline.headline_table``), and one picture, the 3-D RMSE of the same settings; then the paper's Tables 1–2
    and the paired comparisons as rows. The metrics' plausibility counts, where present, get their own table, with
    ``plausibility_reference`` (``plausibility.actual_plausibility``: the test flights' own counts) beside them;
    ``calibration`` (route → its ``forecast_calibration`` record) gets a section: the spec chosen on the route's
    calibration flights against the prior, and its ablation there. ``inputs`` (e.g. ``inputs: radar; no GRIB;
    METAR``, ``pipeline.inputs``) is shown below the counts, near the top."""
    summary = tables.summarise(metrics)
    t1, t2 = tables.paper_table(summary, 1), tables.paper_table(summary, 2)
    ext = tables.extended_table(summary)
    settings_present = tuple(s for s in tables.PAPER_SETTINGS if s in set(metrics["setting"]))
    all_settings = tuple(dict.fromkeys(metrics["setting"]))
    probabilistic = tables.probabilistic_table(ensemble) if ensemble is not None and len(ensemble) else None
    lead = headline.headline_table(summary, probabilistic)
    images: dict[str, bytes] = {HEADLINE_IMAGE: plots.settings_comparison_png(
        metrics, "rmse_3d_m", (lead.line, *lead.baselines), label="3-D RMSE (m)", log_scale=True)}
    for m in sorted(metrics["M"].unique()):
        images[f"boxplots_M{m:g}.png"] = plots.box_plots_png(metrics, m, settings_present or all_settings[:2])
    images["settings_rmse_3d.png"] = plots.settings_comparison_png(metrics, "rmse_3d_m", all_settings)
    images["settings_eta_abs.png"] = plots.settings_comparison_png(metrics, "eta_abs_error_s", all_settings)
    if cluster_map is not None:
        images["cluster_map.png"] = cluster_map
    for name, png in (sample_maps or {}).items():
        images[name] = png
    claims = {(a, b): claim for a, b, claim in COMPARISONS}
    comparisons = headline.comparison_rows(stats.comparison_table(metrics, list(claims)), claims)
    plaus = summarise_plausibility(metrics) if set(VIOLATIONS) <= set(metrics.columns) else None
    if plaus is not None and plausibility_reference is not None and len(plausibility_reference):
        plaus = pd.concat([plaus, summarise_plausibility(plausibility_reference)], ignore_index=True)
    energy = (headline.comparison_rows(stats.comparison_table(ensemble, list(claims), column="energy_score_m"), {})
              if probabilistic is not None else None)
    if probabilistic is not None:
        images["calibration.png"] = plots.calibration_png(probabilistic, tables.coverage_levels_of(ensemble))
    ratios = paper_ratios(summary)
    found = ratios + findings(summary) + forecast_findings(probabilistic, plaus)
    remarks = [f for f in found if f not in ratios] + list(notes or [])
    by_cluster = tables.by_true_cluster(metrics) if "true_cluster" in metrics.columns else None
    n_flights = int(summary["n_flights"].max())
    counts = f"{n_flights} test flights, {int(summary['n_experiments'].max())} experiments per setting and M"
    scope = scope_line(n_flights, calibration)
    lead_caption = _headline_caption(lead)
    lead_picture = (f"3-D RMSE per test-flight run of the same settings at each M, log scale (boxes: quartiles; "
                    f"whiskers 1.5 IQR), {HEADLINE_IMAGE}")
    cmp_title = ("Each claim is that a's 3-D RMSE is below b's. Difference: mean over test flights of (a − b), each "
                 "flight's mean over its runs; 95 % paired-bootstrap interval over flights (2,000 resamples); the "
                 "claim holds only where the interval excludes 0.")
    t1_title = "Table 1. RMSE (metres) for all cases — ours vs the paper"
    t2_title = "Table 2. ATE, CTE & V (metres, signed means) and ETA error (s, mean absolute) — ours vs the paper"
    prob_title = ("Probabilistic scores per setting and M (mean over starts): coverage of the central Q % "
                  "intervals by the actual flight, energy score (m), 10–90 % widths (m, s)")
    plaus_title = ("Physical plausibility: fraction of runs with ≥ 1 violation, and violations per 1000 predicted "
                   "points (below the ground: the field's pressure altitude near the destination, the field elevation "
                   "near the origin, sea level elsewhere; ground speed, vertical rate, "
                   f"turn rate); '{ACTUAL_FLIGHTS}': the test flights' own points after each start")
    energy_title = ("Paired comparisons of the energy score (m, test flights): mean over flights of (a − b), 95 % "
                    "bootstrap interval")
    cal_sections = calibration_sections(calibration or {})
    other_images = [n for n in images if n.startswith(("boxplots", "settings"))]

    md = [f"# {title}", "", counts, ""] + ([inputs, ""] if inputs else []) + [scope, "", "## Where we stand", ""]
    md += [f"**{lead_caption}**", "", headline.headline_markdown(lead), _img_md(HEADLINE_IMAGE, lead_picture), ""]
    md += ["## The paper's Tables 1–2 (test flights)", "", tables.table_markdown(t1, t1_title), "",
           tables.table_markdown(t2, t2_title), ""] + [f"- {r}" for r in ratios] + [""]
    if len(comparisons):
        md += ["## Paired comparisons (test flights)", "", cmp_title, "", headline.comparisons_markdown(comparisons), ""]
    if remarks:
        md += ["## Notes", ""] + [f"- {r}" for r in remarks] + [""]
    md += ["## Measures", "", DEFINITIONS_MD, "## All settings (baselines included)", "", tables.frame_markdown(ext), ""]
    if by_cluster is not None:
        md += ["## By true cluster (3-D RMSE, m)", "", tables.frame_markdown(by_cluster, 0), ""]
    if probabilistic is not None:
        md += ["## Probabilistic scores", "", prob_title, "", tables.frame_markdown(probabilistic, 2), "",
               _img_md("calibration.png", "calibration: coverage vs nominal level"), ""]
        if energy is not None and len(energy):
            md += [energy_title, "", headline.comparisons_markdown(energy), ""]
    if plaus is not None:
        md += ["## Physical plausibility", "", plaus_title, "", tables.frame_markdown(plaus.set_index(["setting", "M"]), 3), ""]
    md += classifier_table.section_markdown(classifier)  # the classifier's accuracy per M and input
    for heading, frame, text in cal_sections:
        md += [f"## {heading}", "", text, "", tables.frame_markdown(frame, 3), ""]
    md += ["## Box plots", ""] + [_img_md(n, n) for n in other_images]
    if cluster_map is not None:
        md += ["## Clusters", "", _img_md("cluster_map.png", "cluster map")]
    if sample_maps:
        md += ["## Sample predictions", ""] + [_img_md(n, n) for n in sample_maps]

    def items(lines: list[str]) -> str:
        return "<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in lines) + "</ul>"

    page = [
        "<!doctype html><html><head><meta charset='utf-8'><title>", html.escape(title), "</title><style>",
        "body{font-family:sans-serif;max-width:1200px;margin:auto} table{border-collapse:collapse;margin:1em 0}"
        " td,th{border:1px solid #999;padding:2px 6px;text-align:right} tr.paper td{color:#666;font-style:italic}"
        " table.comparisons td:first-child{text-align:left} table.headline thead th{text-align:center}"
        " caption{font-weight:bold;text-align:left}"
        " img{max-width:100%}",
        "</style></head><body>", f"<h1>{html.escape(title)}</h1><p>{html.escape(counts)}</p>",
        f"<p>{html.escape(inputs)}</p>" if inputs else "", f"<p>{html.escape(scope)}</p>",
        "<h2>Where we stand</h2>", headline.headline_html(lead, lead_caption),
        _img_html(images[HEADLINE_IMAGE], lead_picture), f"<p>{html.escape(lead_picture)}</p>",
        "<h2>The paper's Tables 1–2 (test flights)</h2>", tables.table_html(t1, t1_title), tables.table_html(t2, t2_title),
        items(ratios) if ratios else "",
    ]
    if len(comparisons):
        page += ["<h2>Paired comparisons (test flights)</h2>", f"<p>{html.escape(cmp_title)}</p>",
                 headline.comparisons_html(comparisons)]
    if remarks:
        page += ["<h2>Notes</h2>", items(remarks)]
    page += ["<h2>Measures</h2><p>", html.escape(DEFINITIONS_MD.replace("**", "")), "</p>",
             "<h2>All settings (baselines included)</h2>", ext.reset_index().to_html(index=False, float_format="%.1f")]
    if by_cluster is not None:
        page += ["<h2>By true cluster (3-D RMSE, m)</h2>", by_cluster.reset_index().to_html(index=False, float_format="%.0f",
                                                                                     formatters={"M": "{:g}".format})]
    if probabilistic is not None:
        page += ["<h2>Probabilistic scores</h2>", f"<p>{html.escape(prob_title)}</p>",
                 probabilistic.reset_index().to_html(index=False, float_format="%.2f", formatters={"M": "{:g}".format}),
                 _img_html(images["calibration.png"], "calibration")]
        if energy is not None and len(energy):
            page += [f"<p>{html.escape(energy_title)}</p>", headline.comparisons_html(energy)]
    if plaus is not None:
        page += ["<h2>Physical plausibility</h2>", f"<p>{html.escape(plaus_title)}</p>",
                 plaus.to_html(index=False, float_format="%.3f", formatters={"M": "{:g}".format})]
    page += classifier_table.section_html(classifier)
    for heading, frame, text in cal_sections:
        page += [f"<h2>{html.escape(heading)}</h2>", f"<p>{html.escape(text)}</p>",
                 frame.reset_index().to_html(index=False, float_format="%.3f")]
    page.append("<h2>Box plots</h2>")
    page += [_img_html(images[n], n) for n in other_images]
    if cluster_map is not None:
        page += ["<h2>Clusters</h2>", _img_html(cluster_map, "cluster map")]
    if sample_maps:
        page += ["<h2>Sample predictions</h2>"] + [_img_html(p, n) for n, p in sample_maps.items()]
    page.append("</body></html>")
    return EvaluationReport("\n".join(md), "".join(page), images, summary, t1, t2, found, comparisons, by_cluster,
                            probabilistic, plaus, energy, lead)
