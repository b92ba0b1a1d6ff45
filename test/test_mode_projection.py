"""
U^T e through the sparse interaction matrix (cd_core.mode_projection).

Reference values: the dense product U^T e of the same SVD (numpy), and the factorization
U = P_CD V S^-1 of the economy SVD (eq. 2). The paper machine's traffic ratio is counted here
from its nonzero entries: (12 nnz + 8 n r) / (8 m r) with nnz = 9714, m = 650, n = r = 130.
"""

import dataclasses

from cd_control.nodes.svd_controller import SvdControllerNode
from cd_control.svd.controller import SvdController
from cd_core.limits import ActuatorLimits
from cd_core.mode_projection import MAX_TRAFFIC_RATIO, ModeProjection
from cd_core.model import load_model, model_from_dict
from cd_design.design import compute_design
from cd_design.design_files import save_design
from cd_design.siso import imc_mode_bank, imc_parameters
from cd_design.svd import plant_svd
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
import yaml

#: A machine like bench_controller's 10,000 x 1,000 one, five times smaller each way: each
#: actuator reaches about 76 of 2,000 lanes.
MEDIUM = {'name': 'medium_2000x200', 'n_actuators': 200, 'n_lanes': 2000,
          'actuator_centres': {'rule': 'uniform', 'spacing_lanes': 10.0,
                               'first_centre_lane': 4.5},
          'response': {'shape': 'vanantwerp2001'}, 'gain_profile': {'shape': 'uniform'},
          'dynamics': {'theta_s': 120.0, 'tau_s': 31.98}}


@pytest.fixture(scope='module')
def medium():
    """Return the medium machine, its interaction matrix and its SVD."""
    model = model_from_dict(MEDIUM)
    g = model.interaction_matrix()
    return model, g, plant_svd(g)


def test_the_paper_machine_stays_dense_with_the_reason():
    """650 x 130: 11.5 % nonzero, the sparse form would read 0.37 of the bytes: dense."""
    model = load_model('paper_machine')
    g = model.interaction_matrix()
    svd = plant_svd(g)
    assert np.count_nonzero(g) == 9714
    projection = ModeProjection(np.asarray(svd.u), np.asarray(svd.v), g)
    ratio = (12 * 9714 + 8 * 130 * 130) / (8 * 650 * 130)
    assert ratio > MAX_TRAFFIC_RATIO
    assert not projection.factored and f'{ratio:.2f}' in projection.reason


def test_factored_equals_the_dense_product(medium):
    """2,000 x 200: factored, and U^T e within 1e-12 of the dense product (max-norm relative)."""
    _, g, svd = medium
    u, v = np.asarray(svd.u), np.asarray(svd.v)
    projection = ModeProjection(u, v, g)
    assert projection.factored and projection.reason == ''
    rng = np.random.default_rng(5)
    for e in (rng.standard_normal(2000), g @ rng.standard_normal(200), np.ones(2000)):
        dense = u.T @ e
        np.testing.assert_allclose(projection(e), dense, rtol=0,
                                   atol=1e-12 * np.max(np.abs(dense)))


def without_zones(g):
    """Return (held, the SVD of P_CD without four zones' columns, its V with their rows zero)."""
    held = np.zeros(g.shape[1], dtype=bool)
    held[[0, 57, 58, g.shape[1] - 1]] = True
    reduced = plant_svd(g[:, ~held])
    v = np.zeros((g.shape[1], reduced.v.shape[1]))
    v[~held] = reduced.v
    return held, reduced, v


def test_zones_off_control_keep_the_factorization(medium):
    """V with zero rows for held zones (the SVD of P_CD without their columns) still factors."""
    _, g, _ = medium
    _, reduced, v = without_zones(g)
    projection = ModeProjection(np.asarray(reduced.u), v, g)
    assert projection.factored
    e = np.random.default_rng(6).standard_normal(2000)
    dense = reduced.u.T @ e
    np.testing.assert_allclose(projection(e), dense, rtol=0, atol=1e-12 * np.max(np.abs(dense)))


def test_a_design_of_another_matrix_stays_dense(medium):
    """U and V of a matrix with one actuator's gain 1 % off are refused, with the deviation."""
    _, g, _ = medium
    other = g.copy()
    other[:, 100] *= 1.01
    svd = plant_svd(other)
    projection = ModeProjection(np.asarray(svd.u), np.asarray(svd.v), g)
    assert not projection.factored and 'U is not P_CD V S^-1' in projection.reason
    e = np.random.default_rng(7).standard_normal(2000)
    np.testing.assert_array_equal(projection(e), svd.u.T @ e)  # the dense product itself


def test_float32_products_stay_dense(medium):
    """The factored form is float64 only."""
    _, g, svd = medium
    projection = ModeProjection(np.asarray(svd.u, dtype=np.float32), np.asarray(svd.v), g)
    assert not projection.factored and projection.reason == 'float32 products'


@pytest.mark.parametrize('limits', [ActuatorLimits(), ActuatorLimits(max_move=0.05,
                                                                     max_bending=0.02)])
def test_closed_loop_setpoints_equal_the_dense_controller(medium, limits):
    """
    Same profiles, 60 samples of a streak with noise: setpoints within 1e-10 relative.

    The dense controller drives the plant; the factored one sees the same profiles (the bench's
    float32 comparison does the same), with and without binding move and bending limits.
    """
    model, g, svd = medium
    controlled = svd.controlled(0.12)
    params = imc_parameters('pi', 495.6, model.theta_s, model.tau_s)

    def controller(interaction):
        bank = imc_mode_bank(params, svd.sigma, controlled, 20.0)
        return SvdController(svd.u, svd.v, bank, controlled, dataclasses.replace(limits),
                             interaction=interaction, sigma=svd.sigma)
    dense, factored = controller(None), controller(g)
    assert factored.mode_projection.factored and not dense.mode_projection.factored
    sim = PlantSimulator(model, SimulatorConfig(noise_std=0.005, seed=2))
    for c in (dense, factored):
        c.start(sim.actuator_positions)
    bound = 0
    for _ in range(60):
        profile = sim.profile()
        step, other = dense.update(profile), factored.update(profile)
        scale = max(np.max(np.abs(step.setpoints)), 1e-300)
        np.testing.assert_allclose(other.setpoints, step.setpoints, rtol=0, atol=1e-10 * scale)
        np.testing.assert_array_equal(other.saturated, step.saturated)
        bound += bool(np.any(step.saturated))
        sim.step(step.setpoints)
    assert (bound > 0) == (limits.max_move < np.inf)  # the limited run did bind


@pytest.mark.ros
def test_svd_controller_reports_how_it_computes_the_mode_error(tmp_path, medium):
    """controller/status `mode_products`: dense (why) on the paper machine, factored here."""
    model, _, _ = medium
    model_file = tmp_path / 'medium.yaml'
    model_file.write_text(yaml.safe_dump(MEDIUM))
    cases = {'paper_machine': load_model('paper_machine'), str(model_file): model}
    found = {}
    for name, case_model in cases.items():
        folder = tmp_path / case_model.name
        save_design(compute_design(case_model, {'lambda': 495.6}), folder)
        context = rclpy.Context()
        rclpy.init(context=context)
        try:
            node = SvdControllerNode(context=context, parameter_overrides=[
                Parameter('model', value=name), Parameter('design_file', value=str(folder))])
            found[case_model.name] = node.status()['mode_products']
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)
    assert found['paper_machine'].startswith('dense (the sparse form would read 0.37')
    assert found['medium_2000x200'] == 'factored'


def test_zones_taken_off_control_keep_the_controller_factored(medium):
    """set_decoupling to the SVD without four zones: still factored, the dense setpoints."""
    model, g, svd = medium
    held, reduced, v = without_zones(g)
    params = imc_parameters('pi', 495.6, model.theta_s, model.tau_s)
    sim = PlantSimulator(model, SimulatorConfig(noise_std=0.005, seed=3))
    controllers = []
    for interaction in (None, g):
        bank = imc_mode_bank(params, svd.sigma, svd.controlled(0.12), 20.0)
        c = SvdController(svd.u, svd.v, bank, svd.controlled(0.12), interaction=interaction)
        c.start(sim.actuator_positions)
        reduced_bank = imc_mode_bank(params, reduced.sigma, reduced.controlled(0.12), 20.0)
        c.set_decoupling(reduced.u, v, reduced_bank, reduced.controlled(0.12), held)
        controllers.append(c)
    dense, factored = controllers
    assert factored.mode_projection.summary == 'factored'
    assert dense.mode_projection.summary == 'dense (no interaction matrix given)'
    for _ in range(20):
        profile = sim.profile()
        step, other = dense.update(profile), factored.update(profile)
        np.testing.assert_allclose(other.setpoints, step.setpoints, rtol=0,
                                   atol=1e-10 * np.max(np.abs(step.setpoints)))
        sim.step(step.setpoints)
