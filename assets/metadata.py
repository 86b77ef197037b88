"""Dagster metadata values shared by the stage modules."""

from __future__ import annotations

import base64
from collections import Counter

import dagster as dg


def png_md(png: bytes, alt: str) -> dg.MetadataValue:
    """A PNG shown inline in the asset's metadata (Markdown with a data URI)."""
    return dg.MetadataValue.md(f"![{alt}](data:image/png;base64,{base64.b64encode(png).decode()})")


def reasons_table(counts: Counter, unit: str) -> dg.MetadataValue:
    """Counted drops (reason → number of ``unit``), largest first."""
    rows = sorted(((k, int(v)) for k, v in counts.items() if v), key=lambda kv: -kv[1])
    return dg.MetadataValue.table(
        records=[dg.TableRecord({"reason": k, unit: v}) for k, v in rows],
        schema=dg.TableSchema(columns=[dg.TableColumn("reason", "string"), dg.TableColumn(unit, "int")]),
    )
