"""
Actuators off control (issue 13, item 3): the reduced decoupling, the detector, the switch.

Reference values: the singular values of P_CD without the off columns from np.linalg.svd of
the column subset (independent of the reduced-SVD shortcut); the best achievable profile of
the remaining zones, (I - U_c U_c^T) d' with d' the disturbance plus the stuck zone's fixed
contribution, U_c from that independent SVD.
"""

from cd_control.svd.controller import SvdController
from cd_control.svd.off_control import off_mask, reduced_svd, StuckZoneDetector
from cd_core.limits import ActuatorLimits, bending
from cd_core.metrics import two_sigma
from cd_core.model import load_model
from cd_design.siso import imc_mode_bank, imc_parameters
from cd_design.svd import plant_svd
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest

T_S, LAMBDA_S, EPSILON = 20.0, 495.6, 0.12
LIMITS = ActuatorLimits.single(minimum=-1.0, maximum=1.0, max_move=0.05, max_bending=1.0)


@pytest.fixture(scope='module')
def paper():
    """Return the paper machine, P_CD and its SVD."""
    model = load_model('paper_machine')
    gain = model.interaction_matrix()
    return model, gain, plant_svd(gain)


def bank_for(model, sigma):
    """Return the IMC-PI mode bank for singular values sigma (epsilon 0.12)."""
    params = imc_parameters('pi', LAMBDA_S, model.theta_s, model.tau_s)
    return imc_mode_bank(params, sigma, sigma > EPSILON, T_S), sigma > EPSILON


def test_reduced_svd_is_the_svd_of_the_column_subset(paper):
    """The reduced singular values equal the SVD of P_CD[:, on]; U' S V'^T rebuilds it."""
    _, gain, svd = paper
    off = off_mask([12, 57], 130)
    u, sigma, v = reduced_svd(svd.u, svd.sigma, svd.v, off)
    np.testing.assert_allclose(sigma, np.linalg.svd(gain[:, ~off], compute_uv=False),
                               rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose((u * sigma) @ v.T, np.where(off, 0.0, gain), atol=1e-13)
    np.testing.assert_array_equal(v[off], 0.0)
    np.testing.assert_allclose(u.T @ u, np.eye(128), atol=1e-12)


@pytest.mark.parametrize('zones, reason', [([130], 'outside'), ([3, 3], 'repeat'),
                                           (list(range(130)), 'nothing left')])
def test_bad_zone_lists_are_refused(zones, reason):
    """Indices outside the array, repeats and all zones off raise with the reason."""
    with pytest.raises(ValueError, match=reason):
        off_mask(zones, 130)


def test_detector_flags_only_the_zone_that_does_not_follow():
    """A zone 0.01 off its setpoints for 3 samples is flagged; a plant-wide hold is not."""
    detector = StuckZoneDetector(10, tolerance=1e-3, samples=3)
    setpoints = np.linspace(0.0, 0.1, 10)
    stuck = setpoints.copy()
    stuck[4] += 0.01
    assert not detector.update(setpoints, stuck).any()
    assert not detector.update(setpoints, np.zeros(10)).any()  # every zone off: no flag
    for _ in range(3):
        flags = detector.update(setpoints, stuck)
    np.testing.assert_array_equal(np.flatnonzero(flags), [4])


def test_stuck_zone_is_found_taken_off_and_the_rest_controlled(paper):
    """Zone 60 sticks at sample 5: flagged, taken off bumplessly, the loop reaches its best."""
    model, gain, svd = paper
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, limits=LIMITS,
                                                stuck_zones=(60,), faults_from_step=5))
    bank, controlled = bank_for(model, svd.sigma)
    controller = SvdController(svd.u, svd.v, bank, controlled, LIMITS, sigma=svd.sigma)
    controller.start(sim.actuator_positions)
    detector = StuckZoneDetector(130, tolerance=1e-4, samples=3)
    switched_at, setpoints = None, []
    for k in range(240):
        step = controller.update(sim.profile())
        setpoints.append(step.setpoints)
        positions = sim.step(step.setpoints)
        flags = detector.update(step.setpoints, positions)
        if switched_at is None and flags.any():
            switched_at = k
            np.testing.assert_array_equal(np.flatnonzero(flags), [60])
            u, sigma, v = reduced_svd(svd.u, svd.sigma, svd.v, flags)
            bank, on = bank_for(model, sigma)
            anchor = positions.copy()
            controller.start(positions)  # the stuck zone's real position is the anchor
            controller.set_decoupling(u, v, bank, on, flags, sigma=sigma)
    assert switched_at is not None and 5 <= switched_at <= 15
    setpoints = np.array(setpoints)
    after = setpoints[switched_at + 1:]
    assert np.all(np.isfinite(setpoints))
    assert np.ptp(after[:, 60]) == 0.0  # the off zone holds
    assert all(np.max(np.abs(bending(s))) <= 1.0 + 1e-9 for s in after)
    assert np.max(np.abs(np.diff(after, axis=0))) <= 0.05 + 1e-9
    # Bumpless: the first setpoints after the switch are one allowed move from where the
    # actuators really were, the stuck zone exactly there.
    jump = setpoints[switched_at + 1] - anchor
    assert np.max(np.abs(jump)) <= 0.05 + 1e-9 and jump[60] == 0.0
    on = np.ones(130, dtype=bool)
    on[60] = False
    u_ref, s_ref, _ = np.linalg.svd(gain[:, on], full_matrices=False)
    u_c = u_ref[:, s_ref > EPSILON]
    residual = sim.disturbance_profile + gain[:, 60] * sim.actuator_positions[60]
    best = two_sigma(residual - u_c @ (u_c.T @ residual))
    assert two_sigma(sim.true_profile) == pytest.approx(best, rel=1e-3)


def test_detector_keeps_the_count_over_samples_without_a_move():
    """Samples in which a zone was not asked to move neither count nor reset (re-anchoring)."""
    detector = StuckZoneDetector(10, tolerance=1e-3, samples=3)
    previous = np.zeros(10)
    asked = np.full(10, 0.01)
    stuck = asked.copy()
    stuck[4] = 0.0
    for _ in range(2):
        assert not detector.update(asked, stuck, previous).any()  # asked, did not follow
        held = stuck.copy()
        assert not detector.update(held, held, held).any()  # re-anchored: nothing asked
    flags = detector.update(asked, stuck, previous)
    np.testing.assert_array_equal(np.flatnonzero(flags), [4])
