# @package _global_
# Run a sweep's jobs as a Slurm job array through submitit (needs
# `pip install hydra-submitit-launcher`, not a dependency of mvmocap). Combine with a sweep:
#   mvmocap run '+experiment=[cameras_sweep,cluster_slurm]' hydra.launcher.partition=cpu
# Local test without Slurm: hydra/launcher=submitit_local.
defaults:
  - override /hydra/launcher: submitit_slurm

hydra:
  launcher:
    timeout_min: 60
    cpus_per_task: 2
    tasks_per_node: 1
    mem_gb: 8
    nodes: 1
    partition: null          # your cluster's partition, e.g. hydra.launcher.partition=cpu
    array_parallelism: 32    # at most this many runs at once
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j
