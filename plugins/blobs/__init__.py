"""Blobs stage: colour blobs per view, fused to 3D blobs with part and person ids."""
