# The paper machine of VanAntwerp, Featherstone and Braatz (2001), section 5, eq. (40)-(44).
# 130 slice-lip actuators (mils), 650 basis-weight sensor lanes (lbs), 5 lanes per actuator.
# The gain profile of eq. (44) is damaged in the seed paper; 'paper_reconstruction' is the
# project's documented reconstruction (see README, 'The paper machine model').
name: paper_machine
n_actuators: 130
n_lanes: 650
# Centre lane (0-based, may be fractional) of each actuator's response: 5 j + 2.
actuator_centres:
  rule: uniform
  spacing_lanes: 5.0
  first_centre_lane: 2.0
# Response of one actuator against the distance k (lanes) from its centre, eq. (43).
response:
  shape: vanantwerp2001
gain_profile:
  shape: paper_reconstruction
units:
  actuator: mils   # slice-lip opening
  measurement: lbs # basis weight
dynamics:
  theta_s: 120.0   # dead time, 2 min
  tau_s: 31.98     # time constant, 0.533 min
