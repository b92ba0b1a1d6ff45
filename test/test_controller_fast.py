"""
The controller's quick sample (issue 10, item 5): the same numbers as the general path.

A sample where no limit binds skips the limits projection and the product V^T u_realized
(it equals the command, V having orthonormal columns). These tests compare that path with an
independent computation of the PI update, with the general path forced on, and check that the
float32 products, the overflow hold and the quick limits test keep their promises.
"""

from dataclasses import asdict, dataclass, FrozenInstanceError, replace

from cd_control.svd.control_step import ControlStep
from cd_control.svd.controller import SvdController
from cd_core.anti_windup import anti_windup_gains
from cd_core.limits import ActuatorLimits
from cd_design.siso import imc_mode_bank, imc_parameters
import numpy as np
import pytest

T_S = 20.0
LAMBDA_S = 495.6
#: Loose limits: range, move and bending all finite, none reached by 0.01-lbs profiles.
LOOSE = ActuatorLimits.single(minimum=-10.0, maximum=10.0, max_move=0.5, max_bending=0.5)


@dataclass(frozen=True)
class NeverAdmits(ActuatorLimits):
    """The same limits, with the quick test switched off: every sample takes the projection."""

    def admits(self, requested: np.ndarray, previous: np.ndarray) -> bool:
        """Return False: send every request through :meth:`report`."""
        return False


def profiles(model, count, scale=0.01, seed=3):
    """Return random lane profiles in lbs, of standard deviation 0.01 by default."""
    return scale * np.random.default_rng(seed).standard_normal((count, model.n_lanes))


def test_second_sample_is_the_pi_update(paper):
    """u_2 = u_0 + V diag(C B e_1 - D e_1 + D e_2) U^T, written out from eq. (14) and (31)."""
    model, svd, controlled, bank = paper
    controller = SvdController(svd.u, svd.v, bank(), controlled, LOOSE, sigma=svd.sigma)
    start = 0.05 * np.sin(np.linspace(0.0, 3.0, model.n_actuators))
    controller.start(start)
    y1, y2 = profiles(model, 2)
    first = controller.update(y1)
    second = controller.update(y2)
    # Bumpless: anchored on the start (u_perp + V V^T u_0, so to rounding).
    np.testing.assert_allclose(first.setpoints, start, rtol=0, atol=1e-15)
    modes = bank()
    e1, e2 = svd.u.T @ -y1, svd.u.T @ -y2
    step = modes.c[:, 0] * modes.b[:, 0] * e1 - modes.d * e1 + modes.d * e2
    expected = start + svd.v @ np.where(controlled, step, 0.0)
    np.testing.assert_allclose(second.setpoints, expected, rtol=0, atol=1e-13)
    assert not second.held and not np.any(second.saturated)


@pytest.mark.parametrize('handling', ['mode_space', 'clipping'])
@pytest.mark.parametrize('limits', [LOOSE, ActuatorLimits(), ActuatorLimits.single(
    minimum=-0.3, maximum=0.3, max_move=0.01, max_bending=0.02)], ids=['loose', 'none', 'tight'])
def test_quick_path_equals_the_general_path(paper, limits, handling):
    """Setpoints and saturation masks agree with a controller that always projects."""
    model, svd, controlled, bank = paper
    quick = SvdController(svd.u, svd.v, bank(), controlled, limits, sigma=svd.sigma,
                          constraint_handling=handling)
    general = SvdController(svd.u, svd.v, bank(), controlled, NeverAdmits(**{
        name: getattr(limits, name) for name in ('lower', 'upper', 'max_move', 'max_bending')}),
        sigma=svd.sigma, constraint_handling=handling)
    for controller in (quick, general):
        controller.start(np.zeros(model.n_actuators))
    # A streak-like bias makes the integrators walk, so the tight limits bind for a while.
    bias = -0.2 * np.exp(-0.5 * ((np.arange(model.n_lanes) - 325) / 20.0) ** 2)
    for y in profiles(model, 60) + bias:
        a, b = quick.update(y), general.update(y)
        # Rounding only: V^T (u_perp + V v - u_perp) is v to a few ulps; a QP of a request
        # already inside the limits returns it to its tolerance (1e-10 asked, 1e-12 seen).
        np.testing.assert_allclose(a.setpoints, b.setpoints, rtol=0, atol=5e-11)
        np.testing.assert_array_equal(a.saturated, b.saturated)


def test_float32_products_stay_close(paper):
    """float32 U^T e and V v: setpoints within 1e-5 relative of float64 over 100 samples."""
    model, svd, controlled, bank = paper
    c64 = SvdController(svd.u, svd.v, bank(), controlled, LOOSE, sigma=svd.sigma)
    c32 = SvdController(svd.u, svd.v, bank(), controlled, LOOSE, product_dtype='float32',
                        sigma=svd.sigma)
    for controller in (c64, c32):
        controller.start(np.full(model.n_actuators, 0.05))
    worst = 0.0
    for y in profiles(model, 100) - 0.05:
        a, b = c64.update(y), c32.update(y)
        assert b.setpoints.dtype == np.float64
        worst = max(worst, np.linalg.norm(b.setpoints - a.setpoints)
                    / np.linalg.norm(a.setpoints))
    # float32 rounds to 6e-8 relative; sums over 650 lanes and the integrators grow that.
    assert 0.0 < worst < 1e-5
    with pytest.raises(ValueError, match='product_dtype'):
        SvdController(svd.u, svd.v, bank(), controlled, product_dtype='float16', sigma=svd.sigma)


def test_overflowing_profile_holds_and_changes_nothing(paper):
    """A profile of 1e308s holds; the next samples equal those of a controller never sent it."""
    model, svd, controlled, bank = paper
    hit = SvdController(svd.u, svd.v, bank(), controlled, LOOSE, sigma=svd.sigma)
    clean = SvdController(svd.u, svd.v, bank(), controlled, LOOSE, sigma=svd.sigma)
    ys = profiles(model, 6)
    for controller in (hit, clean):
        controller.start(np.zeros(model.n_actuators))
        controller.update(ys[0])
    held = hit.update(np.full(model.n_lanes, 1e308))  # U^T e overflows to inf
    assert held.held and 'overflows' in held.reason
    for y in ys[1:]:
        np.testing.assert_array_equal(hit.update(y).setpoints, clean.update(y).setpoints)


def test_admits_is_strict():
    """A request inside every limit is admitted and realized unchanged; a hair outside is not."""
    limits = ActuatorLimits.single(minimum=-1.0, maximum=1.0, max_move=0.1, max_bending=0.05)
    previous = np.zeros(9)
    inside = np.array([0.0, 0.01, 0.03, 0.06, 0.09, 0.09, 0.08, 0.05, 0.02])
    assert limits.admits(inside, previous)
    report = limits.report(inside, previous)
    np.testing.assert_array_equal(report.realized, inside)
    assert not np.any(report.saturated)
    bent = inside.copy()
    bent[4] += 0.06  # second difference at 4: -0.06 - 0.06 - ... beyond 0.05
    moved = inside.copy()
    moved[2] = 0.1  # exactly max_move: counted as binding
    ranged = np.full(9, 0.05)
    for bad in (bent, moved, np.where(np.arange(9) == 3, np.nan, inside)):
        assert not limits.admits(bad, previous)
    assert not ActuatorLimits.single(maximum=0.01).admits(ranged, previous)


def test_cut_sample_is_the_anti_windup_update_written_out(paper):
    """Binding limits: x+ = A x + B e + L (v_r - v) where controlled, the others' state stays 0."""
    model, svd, controlled, bank = paper
    params = imc_parameters('pi', LAMBDA_S, model.theta_s, model.tau_s)
    # Every mode has a controller (and L != 0); the 20 weakest controlled ones are off.
    modes = imc_mode_bank(params, svd.sigma, np.ones_like(controlled), T_S)
    on = controlled.copy()
    on[np.flatnonzero(on)[-20:]] = False
    gains = anti_windup_gains(modes).gains
    assert np.all(gains[~on & controlled] != 0.0)
    limits = ActuatorLimits.single(minimum=-10.0, maximum=10.0, max_move=0.5, max_bending=0.002)
    controller = SvdController(svd.u, svd.v, modes, on, limits, constraint_handling='clipping')
    controller.start(np.zeros(model.n_actuators))
    bias = -0.2 * np.exp(-0.5 * ((np.arange(model.n_lanes) - 325) / 20.0) ** 2)
    controller.update(bias)  # the first sample anchors the modes (bumpless start)
    cut = 0
    for y in profiles(model, 40) + bias:
        x, offset = controller._modes.state.copy(), controller._offset.copy()
        last_modes, u_perp = controller._realized_modes.copy(), controller._u_perp.copy()
        e = svd.u.T @ -y
        a, b, c, d = modes.a[:, 0, 0], modes.b[:, 0], modes.c[:, 0], modes.d
        command = np.where(on, offset + c * x[:, 0] + d * e, last_modes)
        step = controller.update(y)
        realized_modes = svd.v.T @ (step.setpoints - u_perp)
        expected = a * x[:, 0] + np.where(on, b * e + gains[:, 0] * (realized_modes - command),
                                          0.0)
        state = controller._modes.state[:, 0]
        np.testing.assert_allclose(state, expected, rtol=0.0,
                                   atol=1e-12 * np.max(np.abs(expected)))
        assert np.all(state[~on] == 0.0)
        cut += bool(np.any(step.saturated))
    assert cut > 20


def test_a_step_that_acted_is_a_frozen_control_step(paper):
    """The acting sample's ControlStep (built without __init__) is the dataclass, frozen."""
    model, svd, controlled, bank = paper
    controller = SvdController(svd.u, svd.v, bank(), controlled, LOOSE, sigma=svd.sigma)
    controller.start(np.zeros(model.n_actuators))
    step = controller.update(profiles(model, 1)[0])
    assert type(step) is ControlStep and not step.held
    expected = ControlStep(step.setpoints, step.saturated, False, '', 0)
    assert repr(step) == repr(expected) and asdict(step).keys() == asdict(expected).keys()
    assert replace(step, held=True).held and not step.held
    with pytest.raises(FrozenInstanceError):
        step.held = True
