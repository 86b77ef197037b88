"""Domain library: data-driven aircraft trajectory prediction by deep imitation learning.

Pure Python; never imports Dagster (tests/test_layering.py enforces it).
Bastas, Kravaris & Vouros, "Data Driven Aircraft Trajectory Prediction with Deep Imitation Learning".
"""
