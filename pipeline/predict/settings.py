"""The two prediction pipelines of the paper (§5.1), by the names the evaluation and the report use."""

from __future__ import annotations

MULT_POLICIES = "MultPolicies"
"""The pipeline: the classifier picks the cluster, that cluster's GAIL policy predicts (paper §5.1 (a))."""
ONE_POLICY = "OnePolicy"
"""One GAIL policy for all flights, with the five METAR features as extra inputs (paper §5.1 (b))."""

PIPELINES: tuple[str, ...] = (MULT_POLICIES, ONE_POLICY)
