# @package _global_
# Voxel resolution of the visual hull (voxels along the longest side of the capture box),
# up to segmentation (pose off): hull quality, segmentation accuracy and cost.
#   mvmocap run +experiment=resolution_sweep
#   mvmocap aggregate multirun/resolution_sweep/<time> --metric segmentation.voxel_accuracy
defaults:
  - override /pose: none

hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/resolution_sweep/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      reconstruction.resolution: 32,48,64,96,128
