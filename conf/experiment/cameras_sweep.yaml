# @package _global_
# Number of studio cameras (evenly spaced on the ring), whole pipeline including pose.
#   mvmocap run +experiment=cameras_sweep
#   mvmocap aggregate multirun/cameras_sweep/<time> --metric pose.mpjpe_mm
hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/cameras_sweep/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      dataset.num_cameras: 4,6,8,12,16
