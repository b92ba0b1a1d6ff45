"""
The metric of the mode-space projection: H = V_c diag(s_i / k_i) V_c^T + mu (I - V_c V_c^T).

The SVD controller with ``constraint_handling='mode_space'`` projects its request w onto the
limits in this metric, x = argmin_{x in C} (x - w)^T H (x - w), and feeds the realized modes
back by tracking (:meth:`cd_control.svd.controller.SvdController`). k_i is the step a settled, cut
mode i requests per unit of error (:func:`request_gains`: C_i B_i for IMC-PI, from the settled
tracked state for IMC-PID); IMC gains scale as 1 / s_i (eq. 25), so then H is proportional to
G_c^T G_c, and mu is the smallest controlled s_i / k_i. The fixed point of that loop minimises
the PROFILE-space error ||U_c^T (b - G_s x)|| over C, the constrained least squares the CD-MPC
settles at too (:mod:`cd_control.predict.steady_state`); clipping's minimises the ACTUATOR-space
distance ||V_c^T x - S_c^-1 U_c^T b||, the least-squares solution clipped.
"""

from cd_core.lti_bank import SisoBank
import numpy as np

__all__ = ['mode_metric', 'request_gains']


def _tracking_response(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: float,
                       error: float, level: float) -> float:
    """Return the settled request minus the realized position of one cut mode (see below)."""
    norm2 = float(c @ c)
    shift = np.eye(c.size) - np.outer(c, c) / norm2
    # The tracked state x_s (output shifted onto the realized level t = r - offset) settles at
    # x_s = P (A x_s + B e) + c (t - D e) / |c|^2; the next request is C (A x_s + B e) + D e.
    settled = np.linalg.solve(np.eye(c.size) - shift @ a,
                              shift @ b * error + c * (level - d * error) / norm2)
    return float(c @ (a @ settled + b * error) + d * error - level)


def request_gains(modes: SisoBank, controlled: np.ndarray) -> np.ndarray:
    """
    Return k_i, the step a settled, cut mode requests per unit of steady error (r,).

    With the tracking anti-windup of mode_space (:class:`cd_control.svd.controller.SvdController`)
    the state of a mode whose output was cut is shifted along C_i so that its output is the
    realized position r, then advanced with the error e:
    x_s <- P_i (A_i x_s + B_i e) + c_i (r - D_i e) / |c_i|^2, P_i = I - c_i c_i^T / |c_i|^2.
    When that map settles (spectral radius of P_i A_i < 1) the request is r + k_i e. For a
    first-order integrator (IMC-PI) k_i = C_i B_i; for higher orders (IMC-PID with its
    derivative filter) k_i comes from the settled tracked state.

    Raises
    ------
    ValueError
        When a controlled mode's tracking does not settle, its request depends on the position
        itself (no integrator: the fixed point is not the one of the metric), or k_i <= 0.

    """
    controlled = np.asarray(controlled, dtype=bool)
    gains = np.zeros(modes.channels)
    for i in np.flatnonzero(controlled):
        a, b, c, d = modes.a[i], modes.b[i], modes.c[i], float(modes.d[i])
        if not float(c @ c) > 0:
            raise ValueError(f'mode {i}: C = 0, the mode controller has no state to track')
        if np.max(np.abs(np.linalg.eigvals((np.eye(c.size) - np.outer(c, c) / (c @ c)) @ a))) \
                >= 1.0 - 1e-9:
            raise ValueError(f'mode {i}: the tracking anti-windup does not settle for this '
                             'mode controller (spectral radius of P A >= 1)')
        gains[i] = _tracking_response(a, b, c, d, 1.0, 0.0)
        drift = _tracking_response(a, b, c, d, 0.0, 1.0)
        if abs(drift) > 1e-9 or not gains[i] > 0:
            raise ValueError(f'mode {i}: the scaled-mode projection needs integrating mode '
                             f'controllers (IMC-PI or IMC-PID); this one requests {drift:+.3g} '
                             f'per unit of position and {gains[i]:+.3g} per unit of error')
    return gains


def mode_metric(v_matrix: np.ndarray, sigma: np.ndarray, gains: np.ndarray,
                controlled: np.ndarray) -> np.ndarray:
    """
    Return H = V_c diag(s_i / k_i) V_c^T + mu (I - V_c V_c^T), mu = min s_i / k_i (n x n).

    H is divided by its largest weight (the projection does not change, the QP is better
    scaled).
    """
    controlled = np.asarray(controlled, dtype=bool)
    v_c = np.asarray(v_matrix, dtype=float)[:, controlled]
    weights = np.asarray(sigma, dtype=float)[controlled] / np.asarray(gains)[controlled]
    if not weights.size:  # no mode controlled: nothing moves, any metric will do
        return np.eye(v_c.shape[0])
    weights = weights / float(np.max(weights))
    mu = float(np.min(weights)) if weights.size else 1.0
    metric = (v_c * (weights - mu)) @ v_c.T + mu * np.eye(v_c.shape[0])
    return np.asarray(0.5 * (metric + metric.T))
