name: particle_filter
likelihood: voxel          # voxel (3D distance field) | silhouette (mask DTs, the paper)
particles:                 # particles per level
  torso: 150
  arms: 100
  legs: 100
rounds:                    # annealing rounds per level and frame
  torso: 3
  arms: 3
  legs: 3
init_rounds: 8             # rounds per level on an initialisation frame
init_noise: 4.0            # noise multiplier on an initialisation frame
wide_fraction: 0.2         # share of particles with init_noise-times noise in the first round (recovery)
noise:                     # random-walk std per frame: metres / radians
  translation: 0.03
  root: 0.05
  torso: 0.05
  head: 0.08
  arms: 0.2
  legs: 0.15
anneal_decay: 0.6          # noise factor from one round to the next
survival: 0.4              # target ESS / N of each annealing round
resampler: systematic      # systematic | stratified | residual | multinomial (filterpy) | systematic_np
points_per_bone: 4
blob_sigma: 0.05           # metres
blob_weight: 1.0
blob_cap: 3.0              # blob cost quadratic up to blob_cap sigmas, linear beyond (robust)
outside_penalty: 1.0       # silhouette: reward -outside_penalty for a point outside the mask
silhouette_scale: 3.0      # silhouette cost factor (puts it on the voxel cost's scale)
lost_threshold: 1.0        # torso shape cost above which a person is re-initialised
reinit_patience: 1         # frames in a row above lost_threshold before re-initialising (1 = at once)
reinit_compare: false      # keep the tracked pose when the re-initialised one has no lower total cost
silhouette_weight: auto    # weight of the silhouette term added to the voxel term: auto (by camera count; 0 for now: no measured gain) | number
face_gate: 0.5             # metres: ignore a face blob this far below the top of the person's voxels (a hand, or a bare chest, the blob stage called the face); 0 = off
reach: auto                # auto (by camera count: 1 at <= 5 cameras, 0 from 6 on) | weight >= 0 of the body-extent costs, voxels: head top to the top of the person's voxels (torso), lower sole to their bottom (legs); stops a skeleton sinking into a fat hull; where on, the calibration keeps the stature; 0 = off
reach_slack: 1.0           # voxels of those gaps that cost nothing (a few-camera hull's top stands a little above the head)
head_reach: 1.0            # where reach is 0: weight of the head top to the top of the person's voxels on frames without a head or face blob (an unseen head); 0 = off
heights: null              # [P] statures in metres; null (or null entries) = estimate from voxels
field_margin: 3            # empty voxels around a person's box in the distance field
face_target: head         # face blob marks: head (centre; the studio paints the whole head skin) | face
head_refine: true          # Hough-circle head centre from the masks around the face blob, fused over views
masks: amodal             # masks the head refinement and silhouette likelihood read: amodal (each person's full outline) | projection (the projection stage's)
fuse_limbs: false          # arms and legs in one batch (independent given the torso; equal particles/rounds)
ik_fraction: 0.2          # share of a limb's particles drawn by IK onto its blob (random elbow/knee swivel); 0 = off
ik_gate: 0.0              # metres: only a hand/foot predicted this far off its blob gets IK proposals (0 = every limb, every frame)
calibrate: true            # fit the person's segment proportions to their voxels on their first frame
calibrate_prior: 0.1       # std of the log-scale prior of that fit (small = textbook proportions)
calibrate_frames: auto     # then once more on this many tracked frames together (shared proportions, stature kept; 1 = first frame only); auto: 4 from 6 cameras on, else 1
calibrate_spacing: 3       # frames apart, from the first (the joint fit at frame 9 of the person)
calibrate_joint_prior:     # std of the log-scale prior of that joint fit, per segment (the arms' lengths trade against the shoulder width: kept near textbook)
  spine: 0.3
  thigh: 0.3
  shin: 0.3
  upper_arm: 0.1
  forearm: 0.1
  shoulder_width: 0.1
kernels: numba             # numba (compiled kernels, plugins/pose/kernels.py) | numpy (the vectorised reference): the same poses
threads: 1                 # persons searched side by side in threads (the kernels release the GIL); 1 = one after the other
# 2D keypoint reprojection term (issue 17 item 5; plugins/pose/keypoint_term.py): where the
# frame has detector keypoints, each level adds the robust reprojection error of its joints
keypoint_weight: auto      # auto (weight 1 where the frame has keypoints; no keypoints: no term) | number >= 0; 0 = off (the costs without the term exactly)
keypoint_sigma_px: 6.0     # pixel scale of the residual (Huber corner at 3 sigmas, constant from 10)
keypoint_joints: null      # detector points used (null = shoulders, elbows, wrists, hips, knees, ankles)
keypoint_offsets: null     # {joint: [x, y, z]} metres, detector point minus skeleton joint in the joint's frame (null = measured studio offsets: 0)
keypoint_gate_px: 60.0     # a 2D person farther than this from a person's projected pose/blobs is not theirs
keypoint_min_confidence: 0.3  # keypoints below this confidence are ignored
