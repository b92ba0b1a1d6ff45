# Zones 12 and 57 are taken off control at 15 min through the parameter service, as
# `ros2 param set /svd_controller actuators_off_control '[12, 57]'` would: they hold, the
# decoupling is redesigned without their columns and the switch is bumpless.
description: zones 12 and 57 taken off control by a parameter set at 15 min
minutes: 60.0
parameters:
  design:
    lambda: auto
    epsilon: 0.12
  plant_sim:
    disturbance: streak
  svd_controller:
    max_move: 0.05
actions:
  - at_min: 15.0
    node: svd_controller
    set:
      actuators_off_control: [12, 57]
