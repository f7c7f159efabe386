name: voxel_fit
distance: field            # field (signed distance field, trilinear) | kdtree (Open3D nearest voxel)
points_per_bone: 4
depth_fraction: 0.5        # required depth of bone points inside the voxels, capsule radii
blob_sigma: 0.05           # metres
blob_weight: 1.0
prior_weight: 0.05         # pull toward the previous frame's pose
loss: soft_l1              # scipy least_squares robust loss
f_scale: 2.0
max_nfev: 20
heights: null              # [P] statures in metres; null = estimate from voxels
field_margin: 3
face_target: head         # face blob marks: head (centre; the studio paints the whole head skin) | face
head_refine: true          # Hough-circle head centre from the masks around the face blob, fused over views
masks: amodal             # masks the head refinement and silhouette likelihood read: amodal (each person's full outline) | projection (the projection stage's)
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
