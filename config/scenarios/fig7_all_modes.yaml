# The paper's Fig. 7: every one of the 130 modes controlled (epsilon = 0). The loop is stable and
# removes what the actuators can reach, but the weak modes ask for large actuator moves.
description: IMC-PI, mu-optimal lambda, epsilon = 0 (all 130 modes), streak disturbance (Fig. 7)
minutes: 90.0
parameters:
  design:
    lambda: auto
    epsilon: 0.0
  plant_sim:
    disturbance: streak
    uncertainty: none
