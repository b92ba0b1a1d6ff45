# The paper's Fig. 11: full random norm-one input and output perturbation matrices (seeded), so
# the true plant's output directions differ from the design's U. The best achievable 2-sigma in
# the report is the true plant's (from plant_sim/true_gain); the nominal one is beside it.
description: epsilon = 0.12 against a plant with full random block perturbations (Fig. 11)
minutes: 90.0
parameters:
  design:
    epsilon: 0.12
  plant_sim:
    disturbance: streak
    uncertainty: full_block_random
    seed: 0
