# @package _global_
# Run a sweep's jobs on a Ray cluster (needs `pip install hydra-ray-launcher`, not a
# dependency of mvmocap). Combine with a sweep:
#   mvmocap run '+experiment=[k_sweep,cluster_ray]'
#   mvmocap run '+experiment=[k_sweep,cluster_ray]' hydra.launcher.ray.init.address=auto
# `init.address: null` starts a local Ray instance; `auto` joins the running cluster.
defaults:
  - override /hydra/launcher: ray

hydra:
  launcher:
    ray:
      init:
        address: null
      remote:
        num_cpus: 2      # CPUs reserved per run (a run uses 1-2 cores)
        max_calls: 1     # fresh worker process per run
