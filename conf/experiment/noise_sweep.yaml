# @package _global_
# Gaussian sensor noise of the synthetic studio (std, grey levels), whole pipeline.
# With the default `silhouette: given` the noise reaches the colour blobs (and through
# them segmentation and pose); add `silhouette=background` to let it reach the
# silhouettes and the visual hull as well.
#   mvmocap run +experiment=noise_sweep
#   mvmocap aggregate multirun/noise_sweep/<time> --metric segmentation.voxel_accuracy
hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/noise_sweep/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      dataset.noise_std: 0,2,5,10,20
