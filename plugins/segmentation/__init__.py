"""Segmentation stage: person label per occupied voxel (graph cut, baselines)."""
