name: visual_hull
resolution: 64
bounds: null
outside: reject
min_views: null
dilate_px: 0
test: bilinear      # bilinear (any of the 2x2 pixels around the centre: completeness ~1) | center | corners (Open3D rule)
kernels: numba      # numba: compiled carving of the center and bilinear tests | numpy: the reference
