"""Reconstruction plugins: shape from silhouettes as a voxel volume."""
