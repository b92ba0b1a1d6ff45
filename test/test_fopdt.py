"""
The one sampled FOPDT (cd_core.fopdt) against the continuous step response.

Reference: a unit step applied at t = 0 to exp(-theta s) / (tau s + 1) is, at t = k T,
1 - exp(-(k T - theta) / tau) for k T > theta and 0 before (the closed form, exact under a zero-
order hold for a step). Tolerance: 1e-12 absolute (double precision on values of order 1).
"""

from cd_core.fopdt import DelayLine, SampledFopdt
import numpy as np
import pytest


@pytest.mark.parametrize('theta_s', [0.0, 40.0, 47.5, 13.0])
def test_delay_line_and_filter_follow_the_continuous_step(theta_s):
    """DelayLine.advance, SampledFopdt.response and step_response give the sampled step."""
    tau, period = 30.0, 10.0
    dyn = SampledFopdt.from_continuous(theta_s, tau, period)
    t = period * np.arange(1, 25)
    expected = np.where(t > theta_s, 1.0 - np.exp(-(t - theta_s) / tau), 0.0)
    line = DelayLine(dyn, np.zeros(2))
    stepped = np.array([line.advance(np.ones(2))[0] for _ in t])
    np.testing.assert_allclose(stepped, expected, rtol=0, atol=1e-12)
    filtered = dyn.response(np.ones((25, 1)))[1:, 0]
    np.testing.assert_allclose(filtered, expected, rtol=0, atol=1e-12)
    after = expected[dyn.delay:dyn.delay + 8]
    np.testing.assert_allclose(dyn.step_response(8), after, rtol=0, atol=1e-12)


def test_free_response_plus_step_is_the_response_to_the_held_input():
    """free_response + c_i u equals stepping the line with u held (the MPC's prediction)."""
    dyn = SampledFopdt.from_continuous(47.5, 30.0, 10.0)
    rng = np.random.default_rng(1)
    line = DelayLine(dyn, rng.normal(size=3))
    for _ in range(6):
        line.advance(rng.normal(size=3))
    u = rng.normal(size=3)
    predicted = line.free_response(5) + dyn.step_response(5)[:, None] * u[None, :]
    stepped = [line.advance(u) for _ in range(dyn.delay + 5)][dyn.delay:]
    np.testing.assert_allclose(predicted, stepped, rtol=0, atol=1e-12)


def test_bad_dynamics_are_refused():
    """A negative dead time or a time constant of zero is refused with the values."""
    with pytest.raises(ValueError, match='theta'):
        SampledFopdt.from_continuous(-1.0, 30.0, 10.0)
    with pytest.raises(ValueError, match='tau 0'):
        SampledFopdt.from_continuous(0.0, 0.0, 10.0)
