"""Hydra configs of mvmocap, shipped as package data (``conf/<stage>/<plugin>.yaml``)."""
