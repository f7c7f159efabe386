name: visual_hull
resolution: 64
bounds: null
outside: reject
min_views: null
dilate_px: 0
test: center
