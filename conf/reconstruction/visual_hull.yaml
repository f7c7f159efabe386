name: visual_hull
resolution: 64
bounds: null
outside: reject
min_views: null
dilate_px: 0
test: bilinear      # bilinear (any of the 2x2 pixels around the centre: completeness ~1) | center | corners (Open3D rule)
kernels: numba      # numba: compiled carving of the center and bilinear tests | numpy: the reference
tolerate: auto       # views that may reject a voxel inside their outline (mask closed, holes filled): holes where a person's colours match the background; 0 = off; auto: 1 for estimated silhouettes on rigs of 6+ cameras, else 0
tolerate_close: 0.01 # ... closing disc radius, share of the image diagonal
tolerate_holes: 0.01 # ... holes filled up to this share of the image area
tolerate_where: truncated   # truncated: only where the strict hull cuts a tolerant component into parts one above the other (a body cut in two) | everywhere
tolerate_heads: true        # ... and in the space just above each standing person's top (1.0-1.9 m), from the raw masks: a head one view lost to the wall behind it
