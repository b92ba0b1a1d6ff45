"""
The SVD controller's constraint handlings: bumpless switches, a QP not solved, refusals.

References: the definitions (a bumpless switch leaves the setpoints where they were; a hold
returns the last setpoints), and an empty constraint set built by construction.
"""

from cd_control.svd.controller import SvdController
from cd_core.limits import ActuatorLimits, bending
import numpy as np
import pytest

TIGHT = ActuatorLimits.single(minimum=-0.5, maximum=0.5, max_move=0.05, max_bending=0.1)


def streak(model):
    """Return a profile the limits cannot remove (the controller keeps pushing)."""
    lanes = np.arange(model.n_lanes)
    return 0.3 * np.exp(-0.5 * ((lanes - 325) / 15.0) ** 2)  # no plant: the error stays


def test_switching_the_handling_is_bumpless(paper):
    """Switched mid-run either way, the next setpoints equal the last ones (QP tolerance)."""
    model, svd, controlled, bank = paper
    controller = SvdController(svd.u, svd.v, bank(), controlled, TIGHT, sigma=svd.sigma)
    controller.start(np.zeros(model.n_actuators))
    for handling in ('clipping', 'mode_space', 'clipping'):
        for _ in range(15):
            last = controller.update(streak(model)).setpoints
        controller.set_constraint_handling(handling)
        assert controller.constraint_handling == handling
        np.testing.assert_allclose(controller.update(np.zeros(model.n_lanes)).setpoints, last,
                                   rtol=0, atol=5e-9)  # the QP's tolerance on bound zones
    with pytest.raises(ValueError, match='unknown'):
        controller.set_constraint_handling('dykstra')
    assert controller.constraint_handling == 'clipping'


def test_both_handlings_keep_every_limit_and_differ_when_one_binds(paper):
    """Under binding limits both stay inside them; their setpoints differ (other metrics)."""
    model, svd, controlled, bank = paper
    finals = {}
    for handling in ('mode_space', 'clipping'):
        controller = SvdController(svd.u, svd.v, bank(), controlled, TIGHT, sigma=svd.sigma,
                                   constraint_handling=handling)
        controller.start(np.zeros(model.n_actuators))
        previous = controller.setpoints
        for _ in range(80):  # the range binds from about sample 40 (0.0127 per sample)
            step = controller.update(streak(model))
            u = step.setpoints
            assert not step.held and np.max(np.abs(u)) <= 0.5 + 1e-9
            assert np.max(np.abs(u - previous)) <= 0.05 + 1e-9
            assert np.max(np.abs(bending(u))) <= 0.1 + 1e-9
            previous = u
        assert np.any(step.saturated)
        finals[handling] = u
    assert np.max(np.abs(finals['mode_space'] - finals['clipping'])) > 1e-3


def test_a_qp_not_solved_holds_and_is_counted(paper):
    """Positions beyond the bend limit with a tiny move: an empty set, the controller holds."""
    model, svd, controlled, bank = paper
    limits = ActuatorLimits.single(max_move=1e-4, max_bending=0.01)
    for handling in ('mode_space', 'clipping'):
        controller = SvdController(svd.u, svd.v, bank(), controlled, limits, sigma=svd.sigma,
                                   constraint_handling=handling)
        start = np.zeros(model.n_actuators)
        start[60] = 1.0  # second differences of -2 and 1, far beyond 0.01
        controller.start(start)
        step = controller.update(streak(model))
        step = controller.update(streak(model))
        assert step.held and 'limits projection' in step.reason
        np.testing.assert_array_equal(step.setpoints, start)
        assert limits.stats.failed >= 1


def test_mode_space_needs_the_singular_values(paper):
    """Without sigma mode_space cannot form its metric: refused with the reason."""
    model, svd, controlled, bank = paper
    with pytest.raises(ValueError, match='singular values'):
        SvdController(svd.u, svd.v, bank(), controlled, TIGHT)
    # Limits that limit nothing need no metric; clipping needs none either.
    SvdController(svd.u, svd.v, bank(), controlled)
    SvdController(svd.u, svd.v, bank(), controlled, TIGHT, constraint_handling='clipping')
