# Shared by the colour-blob plugins (skin_color, example_based: `defaults: [_colour, _self_]`);
# not a plugin of its own. Areas are fractions of the image area; pixel thresholds are for 640x480.
threads: 1                 # views detected in parallel by this many threads (1 = one after the other)
kernels: numba             # numba: compiled per-view detection (plugins/blobs/kernels.py) | numpy: the reference
min_area: 3.0e-05
max_area: 0.05
morph_close: 1             # radius (pixels) of the closing of each colour mask (0 = off)
fusion:                    # multi-view triangulation (plugins/blobs/triangulation.py)
  max_ray_dist: 0.05       # metres between the two rays of a match
  max_reproj_px: 6.0       # pixels: reprojection error of a supporting view
  min_views: 3             # views a 3D blob needs; auto = 2 on rigs of <= 4 cameras (a face faces 2 of 4: the studio's 4-ring 124 -> 45 mm), else 3
  hull_margin: 1           # voxels around the visual hull
  min_view_share: 0.3      # and at least this share of the cameras (half up): 4 views at 12-14 cameras, 5 at 15-16, 3 below 12
identity:                  # part and person ids over time (plugins/blobs/identity.py), metres unless noted
  max_jump: 0.35
  merge_gate: 0.2
  reacquire_gate: 0.6
  birth_radius: 0.8
  anchor_weight: 0.5       # weight (no unit)
  color_weight: 0.1        # metres per RGB distance / 255
  face_offset_min: 0.03
  min_jump: 0.12
  speed_gate: 1.0          # metres of gate per metre per frame of speed
  component_gate: 0.6
  resolve_dist: 0.045
  bounds_margin: 0.1        # blobs this far outside the capture volume are rejected (< 0: no test)
  min_person_volume: 0.01  # m^3: a person with no blob and less voxel volume near it is absent
  presence_radius: 0.5     # horizontal reach of a person's voxels around its anchor
