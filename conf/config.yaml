# mvmocap run configuration: one config group per stage, one YAML per plugin.
# Swap a plugin:  mvmocap run segmentation=connected_components
# Sweep:          mvmocap run -m segmentation.k=0.1,1,10
# Switch a stage off:  pose=none  (a stage that needs its output must be switched off too)
defaults:
  - dataset: synthetic_handshake
  - silhouette: given
  - reconstruction: visual_hull
  - blobs: skin_color
  - segmentation: graph_cut
  - projection: visible
  - pose: particle_filter
  - smoothing: none   # post-processing of the pose trajectories: none, butterworth, one_euro
  - _self_

seed: 0

# frames of the sequence to process, as a Python slice
frames:
  start: 0
  stop: null
  step: 1

output:
  progress: true      # progress bar on stderr
  artefacts: true     # frames/<index>.npz per frame (voxels, labels, blobs, poses) for `mvmocap render`
  overwrite: false    # a run directory holding a finished run (metrics.json / run.json) is
                      # refused; true deletes that run's files (not others) and runs again
  exports: []         # formats written into exports/ at the end: bvh, trc, c3d, json
                      # (e.g. output.exports=[trc,c3d]; or later: mvmocap export RUN --format ...)

# the frame loop (framework/pipeline.py)
runner:
  overlap: false      # true (= thread): frame t+1's read, silhouettes, hull and blobs on a
                      # second thread while frame t's segmentation, projection and pose run;
                      # process: the stages before overlap_split in a forked worker process
                      # up to two frames ahead, the rest (pose, evaluation, artefacts) here;
                      # the same results in every mode (Linux / macOS: fork; elsewhere
                      # process falls back to thread with a warning)
  overlap_split: null # process only: the first stage of the main process (null = pose)

# gaps in a person's trajectory (absent: out of the capture volume, or not found), after
# the last frame (framework/trajectory.py): a gap of at most max_frames processed frames
# between two tracked ones is interpolated (marked filled); longer ones stay held and
# marked (held). 0 holds every gap.
gaps:
  max_frames: 15

# per-frame health checks (framework/diagnostics.py): one warning line per kind at the
# first frame it happens; counts and warnings go to run.json
diagnostics:
  max_hull_fraction: 0.5  # a hull filling more of the grid is absurd (all-white masks):
                          # blobs, segmentation and projection skip that frame (1 = never)
  min_hull_m3: 0.01       # a non-empty hull below this volume is tiny (a person ~0.1 m^3)
  min_silhouette: 0.001   # a view's mask below this share of the image is empty
  full_silhouette: 0.6    # a view's mask above this share of the image is near-full
  bounds_touch: 0.02      # share of the hull on one side / the top face of the grid
                          # above which the capture volume cuts the people
  max_extent_m: 50.0      # a grid longer than this (m) has bounds in the wrong units

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
