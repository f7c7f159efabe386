# Skin/shoe colour thresholds (OpenCV HSV: H 0..180) + multi-view fusion + identities.
# Areas are fractions of the image area; pixel thresholds are for 640x480.
name: skin_color
color_space: hsv
skin_lower: [5, 60, 50]
skin_upper: [22, 165, 255]
shoe_lower: [50, 110, 40]
shoe_upper: [80, 255, 255]
threads: 1                 # views detected in parallel by this many threads (1 = one after the other; 2 gave no gain on 2 cores)
min_area: 3.0e-05
max_area: 0.05
morph_close: 1
max_ray_dist: 0.05
max_reproj_px: 6.0
min_views: 3
hull_margin: 1
max_jump: 0.35
merge_gate: 0.2
reacquire_gate: 0.6
birth_radius: 0.8
anchor_weight: 0.5
color_weight: 0.1
face_offset_min: 0.03
min_jump: 0.12
speed_gate: 1.0
component_gate: 0.6
resolve_dist: 0.045
