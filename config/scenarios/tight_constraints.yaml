# Tight range and bending limits (the setting of bench/bench_mpc.py, where the CD-MPC runs on
# the same plant): range +-0.5 mils, move 0.05 mils per sample, bending 0.1 mils, enforced by
# the plant and the controller alike.
description: tight range (+-0.5), move (0.05) and bending (0.1) limits, SVD controller
minutes: 60.0
parameters:
  design:
    lambda: auto
    epsilon: 0.12
  plant_sim:
    disturbance: streak
    actuator_min: -0.5
    actuator_max: 0.5
    actuator_max_move: 0.05
    actuator_max_bending: 0.1
  svd_controller:
    actuator_min: -0.5
    actuator_max: 0.5
    max_move: 0.05
    max_bending: 0.1
