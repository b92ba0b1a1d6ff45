"""
Full-block input and output uncertainty with scales shared by all modes, seed section 5.4.

``method: full_block``. Derivation (Theorem 1, Corollary 5, with eq. 13 and 45). Write
P = U Sigma_P V^T (U m x m, V n x n orthogonal after the paper's padding) and K = V Sigma_K U^T.
Then G = U_w G~ V_w^T with U_w = diag(V, U, U, U), V_w = diag(V, U, U, V), G~ being (45) with
P -> Sigma_P, so F_l(G, K) = Q F_l(G~, Sigma_K) Q^T, Q = diag(V, U, U). With full blocks
Delta = diag(Delta_I (n x n), Delta_O (m x m), Delta_P (m x m), the performance block)
Q^T Delta Q has the same structure, so mu is that of F_l(G~, Sigma_K), whose blocks are all
diagonal: after a permutation it is the direct sum of the per-mode 3 x 3 matrices

    M_i = F_l(G~^i, k_i)   (the same M_i as eq. 50 / ``cd_design.mu``, with sigma_i explicit).

What changes with full blocks is the scaling set: a D commuting with a full block is a scalar
times the identity (eq. 16), so D = diag(d1 I_n, d2 I_m, I_m) is SHARED by all modes (d_P = 1),
and (Corollary 5, eq. 32; three full blocks: mu equals the bound, seed [56])

    mu = inf_{d1, d2} max_i sup_omega sigma_max(diag(d1, d2, 1) M_i diag(1/d1, 1/d2, 1)).

The repeated-scalar argument of Theorem 5 no longer removes sigma_i: with k_i = k / sigma_i,
M_i = diag(1/sigma_i, 1, 1) M_1 diag(sigma_i, 1, 1), so mode i sees the effective scale
e_i = d1 / sigma_i. One shared d1 cannot suit singular values spread over a factor of 30: that is
the price of full blocks. For fixed (d1, d2) the per-mode problems are independent (section 4.2):
each mode's controller is the sigma = 1 design for the scales (e_i, d2), divided by sigma_i.

Uncontrolled modes (sigma_i <= epsilon, k_i = 0): performance is asked only in the controlled
output directions (the paper's convention, section 5.2; elsewhere |w_P S| = |w_P| = 250 at DC),
which leaves them the robust-stability block [[0, 0], [w_O sigma_i p, 0]] on (delta_I, delta_O)
(the m - n output directions without an input are left with 0). Its mu is 0 alone, but through
the shared scales it adds sigma_i (d2 / d1) max_omega |w_O p| to the maximum
(``include_uncontrolled``): a full Delta_O can route a controlled mode's error through an
uncontrolled one.

The best shared scales come from the table g(e, d2) of :mod:`cd_design.full_block_scales` (for
any (d1, d2) and any set of modes the objective is max_i g(d1 / sigma_i, d2)), the epsilon sweep
is :mod:`cd_design.full_block_sweep`. The returned design is then re-evaluated mode by mode at its
scales (:func:`shared_scale_peaks`, ``FullBlockResult.mode_peaks``): the exact delay for both
controllers, and the 3rd-order Pade for ``hinf`` (its design model). Times in seconds, s in
rad/s.
"""

from dataclasses import dataclass, field
import time
from typing import List, Optional, Tuple, Union

from cd_core.lti import Lti, ss_response
from cd_core.lti_bank import SisoBank
from cd_core.weights import Weights
from cd_design.dk_discrete import discretize_controller
from cd_design.frequency_grid import seed_scaled_grid
from cd_design.full_block_scales import best_shared_scales, hinf_peak, imc_peaks
from cd_design.full_block_scales import scale_table, ScaleTable
from cd_design.generalized_plant import plant_dynamics, siso_generalized_plant
from cd_design.mu import closed_loop_from_responses, fopdt_response
from cd_design.siso import controller_response, discretize_imc, imc_parameters
from cd_design.tuning import lambda_search_range
import numpy as np
from scipy.optimize import minimize_scalar

__all__ = ['FullBlockResult', 'full_block_design', 'full_block_mode_bank', 'shared_scale_peaks']


@dataclass(frozen=True, eq=False)
class FullBlockResult:
    """
    A full-block design: shared constant scales and one controller per controlled mode.

    Attributes
    ----------
    d1, d2 : float
        Shared scales of Delta_I and Delta_O (d_P = 1).
    mu : float
        max over the controlled modes of sup_omega sigma_max(D M_i D^-1), re-evaluated mode by
        mode (and the uncontrolled term when included); the Pade model for ``hinf`` (its
        design model), the exact delay for ``imc_pi``.
    mu_exact : float
        The same with the exact delay.
    mode_peaks : numpy.ndarray
        Per controlled mode, the peak behind ``mu``.
    uncontrolled_peak : float
        sigma_{k+1} (d2/d1) max|w_O p| (0 when every mode is controlled).
    sigma, controlled : numpy.ndarray
        Singular values (r,) and the controlled mask.
    lambda_s : numpy.ndarray
        IMC lambda per controlled mode (``imc_pi``), seconds.
    omega_rad_s, mu_curve : numpy.ndarray
        The grid and max over controlled modes of sigma_max(D M_i D^-1) at each frequency (the
        curve behind ``mu``, without the constant uncontrolled term).
    controllers : list of Lti
        The continuous controller of each controlled mode for sigma_i (``hinf``; empty for
        ``imc_pi``).
    table : ScaleTable
    seconds : float

    """

    controller: str
    d1: float
    d2: float
    mu: float
    mode_peaks: np.ndarray
    uncontrolled_peak: float
    sigma: np.ndarray
    controlled: np.ndarray
    lambda_s: np.ndarray
    table: ScaleTable
    seconds: float
    mu_exact: float
    omega_rad_s: np.ndarray
    mu_curve: np.ndarray
    controllers: List[Lti] = field(default_factory=list)


def shared_scale_peaks(d1: float, d2: float, sigma: np.ndarray, responses: np.ndarray,
                       theta_s: float, tau_s: float, weights: Weights, omega_rad_s: np.ndarray,
                       pade_order: Optional[int] = None,
                       curve: bool = False) -> Union[np.ndarray, Tuple[np.ndarray, np.ndarray]]:
    """
    Return sup_omega sigma_max(D M_i D^-1) per mode, from M_i of ``cd_design.mu`` and an SVD.

    ``responses`` (modes, N): each mode's own k_i(j omega) (already divided by sigma_i). The
    independent check of the tabulated design: exact delay, or the Pade of ``pade_order``.
    With ``curve``, also the max over modes at each frequency (N,).
    """
    dvec = np.array([d1, d2, 1.0])
    out = np.empty(len(sigma))
    worst = np.zeros(len(omega_rad_s))
    s = 1j * np.asarray(omega_rad_s, float)
    if pade_order is None:
        p = fopdt_response(theta_s, tau_s, s)
    else:
        dyn = plant_dynamics(theta_s, tau_s, pade_order)
        p = ss_response(dyn.A, dyn.B, dyn.C, dyn.D, s)[:, 0, 0]
    for i, (sig, k) in enumerate(zip(sigma, responses)):
        m = closed_loop_from_responses(p, k, sig, *weights.evaluate(s))
        scaled = m * dvec[:, None] / dvec[None, :]
        sv = np.linalg.svd(scaled, compute_uv=False)[:, 0]
        out[i], worst = sv.max(), np.maximum(worst, sv)
    return (out, worst) if curve else out


def full_block_design(sigma: np.ndarray, epsilon: float, theta_s: float, tau_s: float,
                      weights: Weights, controller: str = 'imc_pi',
                      include_uncontrolled: bool = True, table: Optional[ScaleTable] = None,
                      omega_rad_s: Optional[np.ndarray] = None) -> FullBlockResult:
    """
    Return the best shared constant scales (d1, d2) and the per-mode controllers (section 5.4).

    Parameters
    ----------
    sigma : array_like
        Singular values of P_CD (r,), any order.
    epsilon : float
        Modes with sigma > epsilon are controlled.
    theta_s, tau_s : float
        Dead time and time constant, seconds.
    weights : Weights
        The paper's section 5.4 uses tau_p = 8 min: ``Weights(tau_p_s=480.0)``.
    controller : str
        ``imc_pi`` (low order, lambda per mode) or ``hinf`` (full order, per mode).
    include_uncontrolled : bool
        Add the uncontrolled modes' robust-stability term (module docstring).
    table : ScaleTable, optional
        A precomputed :func:`scale_table` (same weights and controller).
    omega_rad_s : array_like, optional
        Frequency grid (default: the plant's 400-point grid of theta and tau).

    """
    start = time.perf_counter()
    omega = (seed_scaled_grid(theta_s, tau_s) if omega_rad_s is None
             else np.asarray(omega_rad_s, float))
    sigma = np.asarray(sigma, dtype=float)
    controlled = sigma > epsilon
    if not np.any(controlled):
        raise ValueError(f'epsilon {epsilon} leaves no controlled mode')
    table = scale_table(theta_s, tau_s, weights, controller, omega_rad_s=omega) \
        if table is None else table
    sig_c = sigma[controlled]
    sig_u = float(sigma[~controlled].max()) if (include_uncontrolled and
                                                np.any(~controlled)) else 0.0
    x = best_shared_scales(table, sig_c, sig_u)
    d1, d2 = float(np.exp(x[0])), float(np.exp(x[1]))
    lambdas = np.full(sig_c.size, np.nan)
    controllers: List[Lti] = []
    responses = np.empty((sig_c.size, omega.size), dtype=complex)
    if controller == 'imc_pi':
        for i, sig in enumerate(sig_c):
            lambdas[i], responses[i] = _best_lambda(d1 / sig, d2, sig, theta_s, tau_s, weights,
                                                    omega)
    else:
        g = siso_generalized_plant(theta_s, tau_s, weights)
        for i, sig in enumerate(sig_c):
            peak0 = float(table(np.log(d1 / sig), np.log(d2)))
            _, (a, b, c, d) = hinf_peak(d1 / sig, d2, g, 1.2 * peak0)
            controllers.append(Lti(a, b, c / sig, d / sig))
            responses[i] = ss_response(a, b, c / sig, d / sig, 1j * omega)[:, 0, 0]
    exact, worst = shared_scale_peaks(d1, d2, sig_c, responses, theta_s, tau_s, weights, omega,
                                      curve=True)
    peaks = exact
    if controller == 'hinf':
        peaks, worst = shared_scale_peaks(d1, d2, sig_c, responses, theta_s, tau_s, weights,
                                          omega, pade_order=3, curve=True)
    unc = sig_u * d2 / d1 * table.w_o_p_peak
    return FullBlockResult(controller, d1, d2, float(max(peaks.max(), unc)), peaks, float(unc),
                           sigma, controlled, lambdas, table, time.perf_counter() - start,
                           float(max(exact.max(), unc)), omega, worst, controllers)


def full_block_mode_bank(result: FullBlockResult, sample_time_s: float) -> SisoBank:
    """
    Return the discrete bank of every mode's own controller (zero rows for uncontrolled modes).

    ``imc_pi``: the step-invariant IMC-PI of each mode's lambda (``siso.discretize_imc``) divided
    by sigma_i; ``hinf``: each mode's 7-state controller by ZOH (see ``cd_design.dk_discrete``).
    Modes in the order of ``result.sigma``.
    """
    rows = np.flatnonzero(result.controlled)
    if result.controller == 'imc_pi':
        parts: List[Tuple[np.ndarray, np.ndarray, np.ndarray, float]] = []
        for lam, sig in zip(result.lambda_s, result.sigma[rows]):
            a, b, c, d = discretize_imc(imc_parameters('pi', lam, result.table.theta_s,
                                                       result.table.tau_s), sample_time_s)
            parts.append((a, b, c / sig, d / sig))
    else:
        for k in result.controllers:
            ad, bd, cd, dd = discretize_controller(k, sample_time_s, 'zoh')
            parts.append((ad, bd[:, 0], cd[0], float(dd[0, 0])))
    q = parts[0][0].shape[0]
    r = result.sigma.size
    a_all, b_all = np.zeros((r, q, q)), np.zeros((r, q))
    c_all, d_all = np.zeros((r, q)), np.zeros(r)
    for i, (a, b, c, d) in zip(rows, parts):
        a_all[i], b_all[i], c_all[i], d_all[i] = a, b, c, d
    return SisoBank(a_all, b_all, c_all, d_all, sample_time_s)


def _best_lambda(e: float, d2: float, sig: float, theta: float, tau: float, weights: Weights,
                 omega: np.ndarray) -> Tuple[float, np.ndarray]:
    """Return (lambda_s, k_i(j omega)) minimizing one mode's scaled peak (bounded Brent)."""
    x = np.array([[np.log(e), np.log(d2)]])
    lo, hi = np.log(lambda_search_range(theta, tau, 'pi'))
    grid = np.linspace(lo, hi, 33)
    vals = imc_peaks(grid, np.repeat(x, grid.size, axis=0), theta, tau, weights, omega)
    j = int(np.argmin(vals))
    sol = minimize_scalar(lambda ll: float(imc_peaks(np.array([ll]), x, theta, tau, weights,
                                                     omega)[0]),
                          bounds=(grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]),
                          method='bounded', options={'xatol': 1e-6})
    lam = float(np.exp(sol.x))
    return lam, controller_response(imc_parameters('pi', lam, theta, tau), omega, sig)
