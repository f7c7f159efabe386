"""Pose stage: one skeleton per person (particle filter, voxel fit).

The plugins are ``particle_filter`` and ``voxel_fit`` (on ``base``, their shared options).
They build on ``kinematics`` (the skeleton's forward kinematics and collisions),
``body_model`` (its body points for batches of poses), ``cues`` (what a person's pose is
scored against), ``initialisation``, ``ik`` (limb proposals), ``annealing`` (the particle
filter's weights and resampling), ``body_calibration`` (proportions) and ``export``.
"""
