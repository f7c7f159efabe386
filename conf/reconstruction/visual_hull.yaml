name: visual_hull
resolution: 64
bounds: null
outside: keep
min_views: null
dilate_px: 0
test: center
