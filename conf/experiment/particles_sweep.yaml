# @package _global_
# Particles per level of the hierarchical particle filter: one number `particles` sets
# the torso, arms and legs levels together (swept 50..1000), whole pipeline.
#   mvmocap run +experiment=particles_sweep
#   mvmocap aggregate multirun/particles_sweep/<time> --metric pose.mpjpe_mm
# Sweep the levels separately instead with, e.g.
#   mvmocap run -m pose.particles.arms=50,150,500 pose.particles.legs=50,150,500
defaults:
  - override /pose: particle_filter

particles: 200
pose:
  particles:
    torso: ${particles}
    arms: ${particles}
    legs: ${particles}

hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/particles_sweep/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      particles: 50,100,200,500,1000
