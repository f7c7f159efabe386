# @package _global_
# Graph-cut data/smoothness weight k (E = k*G + H), segmentation only (pose off).
#   mvmocap run +experiment=k_sweep                       # one run per k, in sequence
#   mvmocap run +experiment=k_sweep hydra/launcher=joblib # in parallel (joblib)
#   mvmocap aggregate multirun/k_sweep/<time> --metric segmentation.voxel_accuracy
defaults:
  - override /segmentation: graph_cut
  - override /pose: none

hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/k_sweep/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      segmentation.k: 0.0001,0.001,0.01,0.1,1,10,100
