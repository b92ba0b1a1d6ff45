# The default demo (the paper's Fig. 8): the streak of Fig. 6 down the middle of the sheet,
# IMC-PI with the mu-optimal lambda, modes with singular value <= epsilon = 0.12 left alone.
description: IMC-PI, mu-optimal lambda, epsilon = 0.12 (118 of 130 modes), streak disturbance (Fig. 8)
minutes: 60.0
parameters:
  design:
    lambda: auto
    epsilon: 0.12
  plant_sim:
    disturbance: streak
    uncertainty: none
