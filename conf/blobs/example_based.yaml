# Colour model learned from examples (HS histograms). examples: [{image, mask, kind}];
# samples: {kind: [[R,G,B], ...]} (null = the studio palette); see the module docstring.
name: example_based
examples: []
samples: null
negative_samples: null
hist_bins: [30, 32]
smooth: 1.0
threshold: 0.5
other_weight: 1.0
min_value: 40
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
