"""
The full-MIMO H-infinity benchmark of seed section 5.1.1, against the SVD design.

:func:`mimo_hinf` is the standard approach the seed could only estimate (section 5.1.1): one
``control.hinfsyn`` on G for the whole plant. :func:`mode_mu` checks a MIMO controller
in the SVD basis (``bench/bench_mimo.py`` runs both). Times in seconds, s in rad/s.
"""

import time
from typing import Tuple

from cd_core.lti import ss_response
from cd_core.weights import Weights
from cd_design.generalized_plant import generalized_plant, plant_dynamics
from cd_design.mu import closed_loop_from_responses, mu_upper_bound
import control as ct
import numpy as np

__all__ = ['mimo_hinf', 'mode_mu']


def mimo_hinf(p_cd: np.ndarray, theta_s: float, tau_s: float, weights: Weights,
              pade_order: int = 3) -> Tuple[ct.StateSpace, float, float]:
    """
    Return (K, gamma, seconds) of one ``control.hinfsyn`` on the full plant (45).

    The standard approach of section 5.1.1 (D = I: an H-inf design, the first K-step of a
    full-MIMO DK-iteration), with python-control's own gamma search, as measured in
    ``measured_anchors.md``.
    """
    p_cd = np.atleast_2d(np.asarray(p_cd, dtype=float))
    g = generalized_plant(p_cd, theta_s, tau_s, weights, pade_order)
    start = time.perf_counter()
    k, _, gamma, _ = ct.hinfsyn(g, p_cd.shape[0], p_cd.shape[1])
    return k, float(gamma), time.perf_counter() - start


def mode_mu(k: ct.StateSpace, u: np.ndarray, sigma: np.ndarray, v: np.ndarray, theta_s: float,
            tau_s: float, weights: Weights, omega_rad_s: np.ndarray,
            pade_order: int = 3) -> Tuple[np.ndarray, float]:
    """
    Return (per-mode peak mu, off-diagonal ratio) of a MIMO controller K in the SVD basis.

    K~(j omega) = V^T K(j omega) U; if K~ is diagonal (the ratio max |off-diagonal| / max |K~|
    says how nearly), K = V diag(k_i) U^T and the repeated-scalar mu of the multivariable loop
    is the largest per-mode mu of M_i with k_i = K~_ii (Corollary 8), here with the Pade plant.
    """
    s = 1j * np.asarray(omega_rad_s, dtype=float)
    kt = np.einsum('ji,wjk,kl->wil', v, ss_response(k.A, k.B, k.C, k.D, s), u)
    diag = np.einsum('wii->wi', kt)
    off = float(np.abs(kt - diag[:, :, None] * np.eye(kt.shape[1])).max() / np.abs(kt).max())
    dyn = plant_dynamics(theta_s, tau_s, pade_order)
    p = ss_response(dyn.A, dyn.B, dyn.C, dyn.D, s)[:, 0, 0]
    w = weights.evaluate(s)
    peaks = np.array([mu_upper_bound(closed_loop_from_responses(p, diag[:, i], sig, *w)).mu.max()
                      for i, sig in enumerate(sigma)])
    return peaks, off
