"""
The true plant's best achievable profile (issue 14: '% of best').

Reference: the invariant that on the nominal plant the integrating loop's steady state is
(I - U_c U_c^T) d. The true plant's steady-state gain itself (PlantSimulator.true_gain) is
tested in test_simulator.py; the closed loop reaching this bound in test_demo.py (Fig. 11).
"""

from cd_control.bags.analysis import true_plant_steady_state
from cd_core.metrics import best_achievable
from cd_core.model import load_model
import numpy as np
import pytest


@pytest.fixture(scope='module')
def model():
    """Return the paper machine."""
    return load_model('paper_machine')


def test_true_plant_steady_state_on_the_nominal_plant_is_the_nominal_bound(model):
    """With G = U Sigma V^T the true-plant formula gives (I - U_c U_c^T) d exactly."""
    u, sigma, vt = np.linalg.svd(model.interaction_matrix(), full_matrices=False)
    on = sigma > 0.12
    d = np.random.default_rng(2).normal(size=650)
    got = true_plant_steady_state(model.interaction_matrix(), d, u[:, on], vt.T[:, on])
    np.testing.assert_allclose(got, best_achievable(d, u[:, on]), rtol=0, atol=1e-10)
