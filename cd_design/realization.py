"""
A well-conditioned, minimal realization of a discrete SISO controller.

The H-infinity controllers of the DK-iteration come out of sb10ad with cond(A) about 1e20 (19
states for the paper's problem): poles at z ~ 1e-16 and 4e-9 (the ZOH images of continuous
poles of -2.2 and -1 rad/s, exp(-|p| T)), and a near-integrator (z = 0.99987, the performance
weight's pole) whose mode is scaled badly against the others. Any realization of a transfer
function with a pole at z ~ 1e-16 has cond(A) >= max |z| / min |z| ~ 1e16, so minimality alone
cannot reach cond(A) <= 1e8; :func:`conditioned_realization` does three things:

1. Splits the poles by ordered real Schur forms and Sylvester equations (no eigenvectors) into
   unstable ones (|z| >= 1, kept as they are), slow ones (``z_floor`` <= |z| < 1) and fast ones
   (|z| < ``z_floor``). The fast part is g z^-1 up to O(|z_fast|) (its ZOH limit: a static
   gain delayed by one sample); it becomes one real state at z = ``z_floor``,
   g (1 - z_floor) / (z - z_floor), with the same DC gain g. On the unit circle that changes
   the response by g z_floor (1 - z) / (z (z - z_floor)), at most 2 |g| z_floor / (1 - z_floor).
2. Balances the slow part (slycot ab09ad, square-root balanced truncation) and drops the states
   whose Hankel singular values are below ``hsv_tol`` times the largest (near pole-zero
   cancellations); the error is at most twice the sum of those dropped. The integral action
   (the near-integrator) has by far the largest Hankel singular value and is always kept.
3. Returns the block-diagonal (unstable, balanced slow part, fast state) realization, D the same,
   and the measured largest relative change of the frequency response up to Nyquist.

``cd_design.dk_discrete`` flags a change above :data:`REALIZATION_TOLERANCE`; the tests check
that the sampled mu is unchanged (``test/test_design_conditioning.py``). Times in seconds.
"""

from typing import NamedTuple, Tuple

from cd_core.lti import Lti
import numpy as np
from scipy import linalg

__all__ = ['ConditionedRealization', 'conditioned_realization', 'REALIZATION_TOLERANCE',
           'response_change']

#: Fast poles |z| below this become one state there (bounds cond(A) near 1 / z_floor).
Z_FLOOR = 1e-6
#: Hankel singular values below this fraction of the largest are dropped (near-cancellations).
HSV_TOL = 1e-8
#: A larger relative change of the response is flagged by the caller (``cd_design.dk_discrete``).
REALIZATION_TOLERANCE = 1e-3


class ConditionedRealization(NamedTuple):
    """The new realization and what it changed (``response_change`` relative, up to Nyquist)."""

    system: Lti
    cond_a: float
    original_cond_a: float
    original_order: int
    response_change: float
    hankel_singular_values: np.ndarray


def response_change(old: Lti, new: Lti, n_frequencies: int = 400) -> float:
    """Return max |K_new - K_old| / |K_old| on a log grid from 1e-6 rad/s to Nyquist."""
    period = old.require_discrete(what='the controller').dt
    omega = np.logspace(-6, np.log10(np.pi / period), n_frequencies)
    k_old = old.response(omega)[:, 0, 0]
    k_new = new.response(omega)[:, 0, 0]
    return float(np.max(np.abs(k_new - k_old) / np.abs(k_old)))


#: A realization (A, B, C) without D.
_Abc = Tuple[np.ndarray, np.ndarray, np.ndarray]


def _split(a: np.ndarray, b: np.ndarray, c: np.ndarray, radius: float) -> Tuple[_Abc, _Abc]:
    """Return (A1, B1, C1) of the poles |z| >= radius and (A2, B2, C2) of the rest, decoupled."""
    t, q, n_slow = linalg.schur(a, output='real',
                                sort=lambda re, im: bool(np.hypot(re, im) >= radius))
    a11, a12, a22 = t[:n_slow, :n_slow], t[:n_slow, n_slow:], t[n_slow:, n_slow:]
    # S = [[I, X], [0, I]] with A11 X - X A22 = -A12 makes S^-1 T S block diagonal.
    x = linalg.solve_sylvester(a11, -a22, -a12) if a12.size else np.zeros(a12.shape)
    bq, cq = q.T @ b, c @ q
    b1 = bq[:n_slow] - x @ bq[n_slow:]
    c2 = cq[:, n_slow:] + cq[:, :n_slow] @ x
    return (a11, b1, cq[:, :n_slow]), (a22, bq[n_slow:], c2)


def _balanced(a: np.ndarray, b: np.ndarray, c: np.ndarray,
              hsv_tol: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return the balanced truncation of a stable discrete (A, B, C) and its Hankel values."""
    from slycot import ab09ad

    n = a.shape[0]
    if n == 0:
        return a, b, c, np.zeros(0)
    hsv = ab09ad('D', 'B', 'N', n, 1, 1, a.copy(), b.copy(), c.copy())[4]  # minimal
    tol = hsv_tol * float(hsv[0])
    nr, ar, br, cr, hsv = ab09ad('D', 'B', 'N', n, 1, 1, a.copy(), b.copy(), c.copy(),
                                 tol=tol)
    return ar[:nr, :nr], br[:nr], cr[:, :nr], np.asarray(hsv)


def conditioned_realization(system: Lti, z_floor: float = Z_FLOOR,
                            hsv_tol: float = HSV_TOL) -> ConditionedRealization:
    """
    Return a minimal, balanced, well-conditioned realization of a discrete SISO K.

    Parameters
    ----------
    system : Lti
        Discrete SISO controller. Poles with |z| >= 1 (rare; an H-inf controller may have
        them) are kept in their real Schur block, unbalanced; the rest is treated as in the
        module notes.
    z_floor : float
        Poles with |z| below it are merged into one state at z = z_floor (module notes).
    hsv_tol : float
        Relative Hankel singular value below which a slow state is dropped.

    Raises
    ------
    ValueError
        For a continuous or a non-SISO controller.

    """
    a, b, c, d = system.require_discrete(what='the controller to condition')
    if b.shape[1] != 1 or c.shape[0] != 1:
        raise ValueError(f'conditioned_realization is for SISO controllers, got {d.shape}')
    # Unstable poles (an H-inf controller may have some) stay in their real Schur block.
    unstable, (a1, b1, c1) = _split(a, b, c, 1.0)
    (a1, b1, c1), (a2, b2, c2) = _split(a1, b1, c1, z_floor)
    a1, b1, c1, hsv = _balanced(a1, b1, c1, hsv_tol)
    blocks_a, blocks_b, blocks_c = [unstable[0], a1], [unstable[1], b1], [unstable[2], c1]
    if a2.size:
        gain = float((c2 @ np.linalg.solve(np.eye(a2.shape[0]) - a2, b2))[0, 0])
        if abs(gain) > hsv_tol * (float(hsv[0]) if hsv.size else 1.0):  # else: unobservable
            scale = np.sqrt(abs(gain) * (1.0 - z_floor))
            blocks_a.append(np.array([[z_floor]]))
            blocks_b.append(np.array([[scale]]))
            blocks_c.append(np.array([[np.sign(gain) * scale]]))
    new = Lti(linalg.block_diag(*blocks_a), np.vstack(blocks_b), np.hstack(blocks_c), d,
              dt=system.dt)
    return ConditionedRealization(new, _cond(new.a), _cond(a), system.order,
                                  response_change(system, new), hsv)


def _cond(a: np.ndarray) -> float:
    """Return the 2-norm condition number of A (1 for no states, 1e300 for a singular A)."""
    return min(float(np.linalg.cond(a)), 1e300) if a.size else 1.0
