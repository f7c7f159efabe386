"""Metrics: one module per topic implementing ``mvmocap_evaluate``."""
