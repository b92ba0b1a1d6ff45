"""
SisoBank's steps: the first-order shortcut is the general row-dot bit for bit (cd_core.lti_bank).

A first-order bank (the IMC-PI mode controllers, q = 1) steps each channel with one product
instead of a batched dot product of one term; the sum of one term is that term, so the values
are the same exactly. Higher orders keep the batched dot product, checked here against the
state equations written out channel by channel.
"""

from cd_core.lti_bank import SisoBank
import numpy as np


def random_bank(channels, order, seed):
    """Return a bank of random stable-ish channels with a random state."""
    rng = np.random.default_rng(seed)
    bank = SisoBank(0.9 * rng.standard_normal((channels, order, order)) / max(order, 1),
                    rng.standard_normal((channels, order)), rng.standard_normal((channels, order)),
                    rng.standard_normal(channels), 20.0)
    # Magnitudes over many decades and both signs: rounding would show if the path changed it.
    bank.reset(rng.standard_normal((channels, order)) * 10.0 ** rng.integers(-8, 8, (channels, 1)))
    return bank


def test_first_order_steps_are_the_row_dot_bit_for_bit():
    """Output C x + D u and next state A x + B u equal einsum's one-term sums exactly."""
    bank = random_bank(130, 1, 4)
    state = bank.state.copy()
    rng = np.random.default_rng(5)
    for _ in range(50):
        u = rng.standard_normal(130) * 10.0 ** rng.integers(-6, 6, 130)
        # The general path's arithmetic (cd_core.lti_bank._einsum_rowdot), written out.
        expected_y = np.einsum('...i,...i->...', bank.c, state) + bank.d * u
        expected_x = np.einsum('...i,...i->...', bank.a, state[:, None, :]) + bank.b * u[:, None]
        np.testing.assert_array_equal(bank.step(u), expected_y)
        np.testing.assert_array_equal(bank.state, expected_x)
        state = expected_x


def test_higher_orders_follow_the_state_equations():
    """Order 3: each channel's y = C_i x_i + D_i u_i, x_i+ = A_i x_i + B_i u_i (loop, 1e-14)."""
    bank = random_bank(20, 3, 6)
    u = np.random.default_rng(7).standard_normal(20)
    before = bank.state.copy()
    y = bank.step(u)
    for i in range(20):
        scale = 1.0 + np.abs(before[i]).max()
        np.testing.assert_allclose(y[i], bank.c[i] @ before[i] + bank.d[i] * u[i], rtol=1e-14,
                                   atol=1e-14 * scale)
        np.testing.assert_allclose(bank.state[i], bank.a[i] @ before[i] + bank.b[i] * u[i],
                                   rtol=1e-14, atol=1e-14 * scale)
    assert bank.state is not before  # a new array: a caller holding the old one can restore it
