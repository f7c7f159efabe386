# Faces, hands and feet from a 2D pose detector's keypoints (plugins/blobs/keypoints.py):
# the take's OpenPose / Pose2Sim JSON files (dataset=folder), or the studio's synthetic
# ones (dataset.keypoints.format=halpe26). No colour is used.
name: keypoints
format: null               # null = the keypoints' own; coco17 | halpe26 | body25 | body25_hands | wholebody133
min_confidence: 0.3        # keypoints below this detector confidence are ignored
group_fusion: true         # fuse each 2D person's hands and feet together (the per-view person grouping)
group_identity: true       # where people touch, a hand or foot goes to the person whose face shares its 2D persons
detector: null             # null | PATH.onnx: an RTMPose-style SimCC model run on the images of frames without keypoints (pip install -e '.[detector]'; nothing is downloaded)
detector_threads: 0        # ONNX Runtime threads (0: its default)
detector_boxes: hull       # the detector's person boxes: hull (visual-hull components projected) | silhouette (each view's regions)
kernels: numba             # numba: the fusion's compiled kernels (plugins/blobs/kernels.py) | numpy: the reference
fusion:                    # multi-view triangulation (plugins/blobs/triangulation.py)
  max_ray_dist: 0.08       # metres between the two rays of a match (keypoints are noisier than colour blobs)
  max_reproj_px: 12.0      # pixels: reprojection error of a supporting view (6 with 3 px noise loses views: 19 mm vs 16 mm)
  min_views: 3
  hull_margin: 1           # voxels around the visual hull
  min_view_share: 0.0      # share of the cameras a blob also needs (0 = off; the colour plugins use 0.3; not measured with keypoints)
identity:                  # part and person ids over time (plugins/blobs/identity.py), metres unless noted
  max_jump: 0.35
  merge_gate: 0.2
  reacquire_gate: 0.6
  birth_radius: 0.8
  anchor_weight: 0.5       # weight (no unit)
  color_weight: 0.0        # keypoint blobs have no colour
  face_offset_min: 0.03
  min_jump: 0.12
  speed_gate: 1.0          # metres of gate per metre per frame of speed
  component_gate: 0.6
  resolve_dist: 0.045
  bounds_margin: 0.1       # blobs this far outside the capture volume are rejected (< 0: no test)
  min_person_volume: 0.01  # m^3: a person with no blob and less voxel volume near it is absent
  presence_radius: 0.5     # horizontal reach of a person's voxels around its anchor
