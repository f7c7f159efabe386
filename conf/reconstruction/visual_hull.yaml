name: visual_hull
resolution: 64
bounds: null
outside: reject
min_views: null
dilate_px: 0
test: bilinear      # bilinear (any of the 2x2 pixels around the centre: completeness ~1) | center | corners (Open3D rule)
kernels: numba      # numba: compiled carving of the center and bilinear tests | numpy: the reference
tolerate: 0          # views that may reject a voxel inside their outline (mask closed, holes filled): holes where a person's colours match the background; 0 = off
tolerate_close: 0.01 # ... closing disc radius, share of the image diagonal
tolerate_holes: 0.01 # ... holes filled up to this share of the image area
