name: visual_hull
resolution: 64
bounds: null
outside: reject
min_views: null
dilate_px: 0
test: center        # center | bilinear (2x2 pixels around the centre) | corners (Open3D rule)
