# Retuning on line: the design starts sluggish (lambda = 25 min), then after 15 simulated minutes
# the controller's lambda is set to 495.6 s through its parameter service, as
# `ros2 param set /svd_controller lambda 495.6` would; the change is in /parameter_events, in the
# bag and in metrics.json's parameter_changes. 495.6 s is near, not at, the mu-optimal lambdas:
# 495.9 s (8.26 min) for the paper's continuous analysis, 515.3 s for the sampled loop that runs;
# the live gate accepts it (its sampled robust-stability mu is 0.41, below 1).
description: lambda 1500 s, retuned to 495.6 s at 15 min through the parameter service
minutes: 60.0
parameters:
  design:
    lambda: 1500.0
    epsilon: 0.12
  plant_sim:
    disturbance: streak
    uncertainty: none
actions:
  - at_min: 15.0
    node: svd_controller
    set:
      lambda: 495.6
