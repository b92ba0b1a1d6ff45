"""
The true plant's steady-state gain and best achievable profile (issue 14: '% of best').

References: the perturbation matrices written out by hand as in test_controller (w_I(0) =
w_O(0) = 0.1, the Pade perturbations' DC gain +-0.1); the invariant that on the nominal plant
the integrating loop's steady state is (I - U_c U_c^T) d.
"""

from cd_control.analysis import true_plant_steady_state
from cd_core.metrics import best_achievable
from cd_core.model import load_model
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest


@pytest.fixture(scope='module')
def model():
    """Return the paper machine."""
    return load_model('paper_machine')


def test_steady_state_gain_of_each_perturbation(model):
    """full_block: (I + 0.1 D_O) P (I + 0.1 D_I); pade: 1.21 P; neg_pade: 0.81 P; none: P."""
    p = model.interaction_matrix()
    sim = PlantSimulator(model, SimulatorConfig(uncertainty='full_block_random', seed=3))
    pert = sim._perturbation
    left, right = np.eye(650) + 0.1 * pert.output_matrix, np.eye(130) + 0.1 * pert.input_matrix
    by_hand = left @ p @ right
    np.testing.assert_allclose(sim.true_gain(), by_hand, rtol=1e-9, atol=1e-12)
    for name, factor in (('pade_delay', 1.1 ** 2), ('neg_pade_delay', 0.9 ** 2), ('none', 1.0)):
        gain = PlantSimulator(model, SimulatorConfig(uncertainty=name)).true_gain()
        np.testing.assert_allclose(gain, factor * p, rtol=1e-9, atol=1e-12)


def test_true_plant_steady_state_on_the_nominal_plant_is_the_nominal_bound(model):
    """With G = U Sigma V^T the true-plant formula gives (I - U_c U_c^T) d exactly."""
    u, sigma, vt = np.linalg.svd(model.interaction_matrix(), full_matrices=False)
    on = sigma > 0.12
    d = np.random.default_rng(2).normal(size=650)
    got = true_plant_steady_state(model.interaction_matrix(), d, u[:, on], vt.T[:, on])
    np.testing.assert_allclose(got, best_achievable(d, u[:, on]), rtol=0, atol=1e-10)
