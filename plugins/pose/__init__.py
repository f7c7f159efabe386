"""Pose stage: one skeleton per person (particle filter, voxel fit)."""
