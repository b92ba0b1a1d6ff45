# Two beams on one moisture profile (config/models/moisture_two_beams.yaml): the steady state
# predict computes against the closed loops of the clipping SVD controller, the constraint-aware
# one and the CD-MPC. A multi-beam plant: the demo runs these loops in the simulator core
# (cd_control.launch.demo_beams), sample by sample, not through the ROS nodes.
description: "two beams (91 + 14 zones) on one moisture profile: predicted steady state against the closed loops of clipping SVD, constraint-aware SVD and CD-MPC"
minutes: 180.0
parameters:
  plant_sim:
    model: moisture_two_beams
