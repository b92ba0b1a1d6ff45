# The paper's Fig. 9: the real plant differs from the model by Delta_I = Delta_O = a 3rd-order
# Pade approximation of a 2 min delay (times the uncertainty weights); the design is nominal.
description: epsilon = 0.12 against a plant perturbed by a +Pade delay (Fig. 9)
minutes: 90.0
parameters:
  design:
    epsilon: 0.12
  plant_sim:
    disturbance: streak
    uncertainty: pade_delay
