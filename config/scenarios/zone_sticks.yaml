# Zone 60 (on the flank of the streak) sticks after 15 simulated minutes. The controller notices
# that its positions no longer follow the setpoints, reports it (controller/status stuck_zones)
# and, with auto_off_control, takes it off control: the decoupling is redesigned without it.
description: zone 60 sticks at 15 min, found and taken off control (auto_off_control)
minutes: 60.0
parameters:
  design:
    lambda: auto
    epsilon: 0.12
  plant_sim:
    disturbance: streak
    stuck_zones: [60]
    faults_from_step: 45
  svd_controller:
    max_move: 0.05
    auto_off_control: true
    stuck_tolerance: 0.0001
