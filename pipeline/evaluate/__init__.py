"""Evaluation stage (paper §5.1–5.2): DTW-matched accuracy measures, prediction runs and reports."""
