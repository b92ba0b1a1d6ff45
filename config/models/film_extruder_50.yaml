# A square, symmetric example: a flat-die film extruder with 50 die bolts and 50 gauge lanes.
# Each bolt moves its own lane and, less, its neighbours (a symmetric Toeplitz interaction matrix).
# Illustrative numbers, not an identified machine: it keeps the code general (m = n).
name: film_extruder_50
n_actuators: 50
n_lanes: 50
actuator_centres:
  rule: uniform
  spacing_lanes: 1.0
  first_centre_lane: 0.0
response:
  shape: table
  # c_k for k = 0, 1, 2, 3 lanes from the bolt's centre (microns per unit bolt heat).
  coefficients: [1.0, 0.55, 0.18, 0.03]
gain_profile:
  shape: uniform
  value: 1.0
dynamics:
  theta_s: 30.0
  tau_s: 60.0
