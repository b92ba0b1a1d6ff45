# The paper's Fig. 10: as Fig. 9 with the opposite sign of the perturbation.
description: epsilon = 0.12 against a plant perturbed by a -Pade delay (Fig. 10)
minutes: 90.0
parameters:
  design:
    epsilon: 0.12
  plant_sim:
    disturbance: streak
    uncertainty: neg_pade_delay
