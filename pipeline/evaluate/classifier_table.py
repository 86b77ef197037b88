"""The cluster classifier's accuracy on the test flights, per M and per input (the report's classifier section).

Every start of the evaluation (``build_starts``) carries each variant's cluster (``ClusterClassifier.predict_starts``):
the paper's METAR forest, the runway in use alone, the flown track alone, all of them combined, runway in use +
flown track (what a lake without METAR gets) and the majority cluster (the paper's classifier without METAR).
"""

from __future__ import annotations

import html

import numpy as np
import pandas as pd

from pipeline.cluster.classifier import VARIANTS
from pipeline.evaluate.starts import RouteTestSet, build_starts

TITLE = "Cluster classifier: accuracy on the test flights per M and input"
TEXT = ("Share of test flights whose predicted cluster is their true one, at each start. METAR: the destination's "
        "report in force at t0 + the mean training duration (the paper's); runway in use: the clusters and landing "
        "directions of the last landings strictly before the start; flown track: the open-end nDTW of the track "
        "flown up to the start to each cluster's medoid (Bayes, with the strategic forest as prior). 'used' is the "
        "cluster MultPolicies and the medoid were given. Empty: the input is not in the lake.")


def classifier_accuracy(tests: list[RouteTestSet], start_fractions) -> pd.DataFrame:
    """One row per (route, M): the number of test flights, the inputs of the cluster used and each variant's
    accuracy (NaN where the variant lacks an input); routes without a classifier are left out."""
    rows = []
    for test in tests:
        if test.classifier is None:
            continue
        table = build_starts(test, start_fractions).table
        truth = table["true_cluster"].astype(str).to_numpy()
        for m in sorted(table["M"].unique()):
            sel = np.isclose(table["M"].to_numpy(dtype=float), m)
            row = {"route": test.route.name, "M": float(m), "n_flights": int(table.loc[sel, "flight_id"].nunique()),
                   "inputs": str(table.loc[sel, "classifier_inputs"].iat[0])}
            for v in VARIANTS:
                col = f"cluster_{v}"
                row[v] = float((table.loc[sel, col].astype(str).to_numpy() == truth[sel]).mean()) if col in table \
                    else float("nan")
            row["used"] = float((table.loc[sel, "predicted_cluster"].astype(str).to_numpy() == truth[sel]).mean())
            rows.append(row)
    return pd.DataFrame(rows, columns=["route", "M", "n_flights", "inputs", *VARIANTS, "used"])


def _display(table: pd.DataFrame) -> pd.DataFrame:
    return table.rename(columns=VARIANTS).set_index(["route", "M"])


def section_markdown(table: pd.DataFrame | None) -> list[str]:
    """The report's Markdown lines (none without a table)."""
    if table is None or not len(table):
        return []
    return [f"## {TITLE}", "", TEXT, "", _display(table).to_markdown(floatfmt=".3f"), ""]


def section_html(table: pd.DataFrame | None) -> list[str]:
    """The report's HTML fragments (none without a table)."""
    if table is None or not len(table):
        return []
    return [f"<h2>{html.escape(TITLE)}</h2>", f"<p>{html.escape(TEXT)}</p>",
            _display(table).reset_index().to_html(index=False, float_format="%.3f", na_rep="",
                                                  formatters={"M": "{:g}".format})]
