# The tight limits of tight_constraints, with the CD-MPC in place of the SVD controller (the
# same design topics, plant and limits): the MPC side of the comparison of bench/bench_mpc.py.
description: tight range (+-0.5), move (0.05) and bending (0.1) limits, CD-MPC (Hp 8, Hu 1)
minutes: 60.0
controller: mpc_controller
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
  mpc_controller:
    actuator_min: -0.5
    actuator_max: 0.5
    max_move: 0.05
    max_bending: 0.1
