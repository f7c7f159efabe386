"""Projection stage: per-person masks in every view from the labelled voxels."""
