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

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
