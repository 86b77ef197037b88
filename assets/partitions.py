"""Partitions: monthly from the first landing month; one dynamic partition per trajectory cluster."""

from __future__ import annotations

import dagster as dg

from assets.settings import ENVIRONMENT
from pipeline.lake import partition_key_of_month

MONTHS = dg.MonthlyPartitionsDefinition(start_date=partition_key_of_month(ENVIRONMENT.first_month))
"""Landing months (``YYYY-MM-01`` keys). No end date: a month that lands later becomes a partition without a
code reload. A month without radar files in a run over several months is a gap, skipped and listed by
``landing_inventory``; a run none of whose months has radar files is a clear error."""

CLUSTERS = dg.DynamicPartitionsDefinition(name="clusters")
"""Cluster keys ``{route}-c{k}`` added/removed by ``trajectory_clusters`` (paper §4.1, MultPolicies)."""
