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

Computation: g(e, d2) = min over the mode controller of sup_omega sigma_max(diag(e, d2, 1) M_1
diag(1/e, 1/d2, 1)) is tabulated once over log e and log d2, and then for any (d1, d2) and any set
of modes the objective is max_i g(d1 / sigma_i, d2), which makes the epsilon sweep (every possible
set of controlled modes) nearly free. ``imc_pi``: the per-mode minimum over the IMC lambda
(vectorized golden section in log lambda over all table points). ``hinf``: the per-mode H-inf
optimum with constant scales (one sb10ad bisection per table point; the paper's full-order
design), evaluated, like the seed, on its design model (3rd-order Pade): its exact-delay peak is
far higher (``mu_exact``; the reason is in ``cd_design.dk``). sigma_max of the scaled 3 x 3
matrices comes from the invariants of M (|m_jk|^2, squared 2 x 2 minors, |det M|^2), so a new
scaling costs one matrix product. The returned design is then re-evaluated mode by mode at its
scales (``FullBlockResult.mode_peaks``).
"""

from dataclasses import dataclass, field
from functools import cached_property
import time
from typing import Any, List, Optional, Tuple, Union

from cd_core.lti import Lti, ss_response
from cd_core.lti_bank import SisoBank
from cd_core.weights import Weights
from cd_design.dfit import DFit
from cd_design.dk import discretize_controller
from cd_design.frequency_grid import seed_scaled_grid
from cd_design.generalized_plant import plant_dynamics, scaled_plant, siso_generalized_plant
from cd_design.golden import golden_section
from cd_design.hinf import hinf_synthesis
from cd_design.mu import closed_loop_from_responses, fopdt_response
from cd_design.sigma3 import invariants, scaled_sigma_max
from cd_design.siso import controller_response, discretize_imc, imc_parameters
from cd_design.tuning import lambda_search_range
import numpy as np
from scipy.interpolate import RegularGridInterpolator
from scipy.optimize import minimize, minimize_scalar

__all__ = ['CONTROLLERS', 'EpsilonSweep', 'FullBlockResult', 'ScaleTable', 'full_block_design',
           'full_block_mode_bank', 'mu_against_epsilon', 'scale_table',
           'shared_scale_peaks']

CONTROLLERS = ('imc_pi', 'hinf')


@dataclass(frozen=True, eq=False)
class ScaleTable:
    """
    g(e, d2): the best per-mode peak for the effective scales (e = d1 / sigma_i, d2).

    Attributes
    ----------
    log_e, log_d2 : numpy.ndarray
        Natural-log grids, shapes (Ne,), (Nd,).
    peak : numpy.ndarray
        g, shape (Nd, Ne).
    lambda_s : numpy.ndarray
        The minimizing IMC lambda (s) per point (``imc_pi``; NaN for ``hinf``).
    controller : str
        ``imc_pi`` or ``hinf``.
    w_o_p_peak : float
        max over omega of |w_O(j omega) p(j omega)| (the uncontrolled-mode term).
    seconds : float
        Time to build the table.
    theta_s, tau_s : float
        The dynamics it was built for, seconds.

    """

    log_e: np.ndarray
    log_d2: np.ndarray
    peak: np.ndarray
    lambda_s: np.ndarray
    controller: str
    w_o_p_peak: float
    seconds: float
    theta_s: float = 0.0
    tau_s: float = 0.0

    @cached_property
    def _interpolator(self) -> RegularGridInterpolator:
        return RegularGridInterpolator((self.log_d2, self.log_e), np.log(self.peak),
                                       method='cubic' if min(self.peak.shape) > 3 else 'linear')

    def __call__(self, log_e: np.ndarray, log_d2: float) -> np.ndarray:
        """Return g at log e (any shape) and one log d2, cubic in both (clamped to the grid)."""
        interp = self._interpolator
        le = np.clip(np.asarray(log_e, float), self.log_e[0], self.log_e[-1])
        ld = np.clip(float(log_d2), self.log_d2[0], self.log_d2[-1])
        pts = np.stack([np.full(le.size, ld), le.ravel()], axis=1)
        return np.asarray(np.exp(interp(pts)).reshape(le.shape))


def _imc_peaks(log_lam: np.ndarray, x: np.ndarray, theta: float, tau: float, weights: Weights,
               omega: np.ndarray) -> np.ndarray:
    """Return sup_omega sigma_max of the scaled IMC-PI M_1 for paired (lambda_j, x_j)."""
    s = 1j * omega
    lam = np.exp(log_lam)[:, None]
    k = tau / lam * (1.0 + 1.0 / (tau * s[None, :]))  # eq. (31), sigma = 1
    m = closed_loop_from_responses(fopdt_response(theta, tau, s), k, 1.0, *weights.evaluate(s))
    a1, a2, c3 = invariants(m)
    return np.asarray(scaled_sigma_max(a1, a2, c3, x[:, None, :]).max(axis=1))


def _imc_table(log_e: np.ndarray, log_d2: np.ndarray, theta: float, tau: float,
               weights: Weights, omega: np.ndarray,
               chunk: int = 256) -> Tuple[np.ndarray, np.ndarray]:
    """Return (peak, lambda) over the (log_d2, log_e) grid, minimized over lambda."""
    x = np.stack(np.meshgrid(log_e, log_d2), axis=-1).reshape(-1, 2)

    def f(ll: np.ndarray) -> np.ndarray:  # ll paired with the rows of x
        return np.concatenate([_imc_peaks(ll[j:j + chunk], x[j:j + chunk], theta, tau, weights,
                                          omega) for j in range(0, ll.size, chunk)])

    lo, hi = np.log(lambda_search_range(theta, tau, 'pi'))
    coarse = np.linspace(lo, hi, 17)
    best = np.stack([f(np.full(len(x), ll)) for ll in coarse], axis=1)
    idx, step = np.argmin(best, axis=1), coarse[1] - coarse[0]
    # The bracket of two coarse steps shrinks to 0.618^24 ~ 1e-5 of its width.
    found = golden_section(f, np.maximum(coarse[idx] - step, lo),
                           np.minimum(coarse[idx] + step, hi), 24)
    shape = (log_d2.size, log_e.size)
    return (np.minimum(found.best_f, best.min(axis=1)).reshape(shape),
            np.exp(found.best_x).reshape(shape))


def _hinf_peak(e: float, d2: float, g: Any, upper: float) -> Tuple[float, Lti]:
    """Return (gamma, controller) of the sigma = 1 problem with constant scales (e, d2)."""
    def const(v: float) -> DFit:
        return DFit(np.array([v]), np.array([1.0]), 0.0, 0.0)

    syn = hinf_synthesis(scaled_plant(g, const(e), const(d2)), upper, suboptimality=0.001)
    return syn.gamma, syn.controller


def scale_table(theta_s: float, tau_s: float, weights: Weights, controller: str = 'imc_pi',
                log_e: Optional[np.ndarray] = None, log_d2: Optional[np.ndarray] = None,
                omega_rad_s: Optional[np.ndarray] = None) -> ScaleTable:
    """
    Tabulate g(e, d2) (module docstring) for the IMC-PI or the H-inf mode controller.

    Defaults: log e over 1e-4..1e3 (6 points per decade), log d2 over 1e-2..1e2 (4 per decade),
    the seed's 400-point grid scaled to the plant (``frequency_grid.seed_scaled_grid``).
    ``hinf`` uses a 3rd-order Pade.
    """
    start = time.perf_counter()
    omega = (seed_scaled_grid(theta_s, tau_s) if omega_rad_s is None
             else np.asarray(omega_rad_s, float))
    log_e = np.log(np.logspace(-4, 3, 43)) if log_e is None else np.asarray(log_e, float)
    log_d2 = np.log(np.logspace(-2, 2, 17)) if log_d2 is None else np.asarray(log_d2, float)
    if controller == 'imc_pi':
        peak, lam = _imc_table(log_e, log_d2, theta_s, tau_s, weights, omega)
    elif controller == 'hinf':
        g = siso_generalized_plant(theta_s, tau_s, weights)
        peak = np.empty((log_d2.size, log_e.size))
        upper = 10.0
        for i, ld in enumerate(log_d2):
            for j, le in enumerate(log_e):
                peak[i, j] = _hinf_peak(np.exp(le), np.exp(ld), g, upper)[0]
                upper = 1.2 * peak[i, j]
            upper = 1.2 * peak[i, 0]
        lam = np.full_like(peak, np.nan)
    else:
        raise ValueError(f"controller '{controller}' is unknown (use one of {CONTROLLERS})")
    s = 1j * omega
    w_o_p = float(np.max(np.abs(weights.w_o(s) / (tau_s * s + 1.0))))
    return ScaleTable(log_e, log_d2, peak, lam, controller, w_o_p, time.perf_counter() - start,
                      float(theta_s), float(tau_s))


def _objective(table: ScaleTable, x: np.ndarray, sigma_c: np.ndarray, sigma_u: float) -> float:
    """Return max_i g(d1 / sigma_i, d2) (+ the uncontrolled term) at x = (log d1, log d2)."""
    value = float(np.max(table(x[0] - np.log(sigma_c), x[1])))
    if sigma_u > 0:
        value = max(value, sigma_u * np.exp(x[1] - x[0]) * table.w_o_p_peak)
    return value


def _best_scales(table: ScaleTable, sigma_c: np.ndarray, sigma_u: float) -> np.ndarray:
    """Return (log d1, log d2) minimizing the shared-scale objective: grid, then Nelder-Mead."""
    log_d1 = np.linspace(table.log_e[0] + np.log(sigma_c.min()),
                         table.log_e[-1] + np.log(sigma_c.max()), 161)
    grid = np.array([[_objective(table, np.array([l1, ld]), sigma_c, sigma_u) for l1 in log_d1]
                     for ld in table.log_d2])
    i, j = np.unravel_index(np.argmin(grid), grid.shape)
    arg = np.array([log_d1[j], table.log_d2[i]])
    sol = minimize(lambda x: _objective(table, x, sigma_c, sigma_u), arg, method='Nelder-Mead',
                   options={'xatol': 1e-4, 'fatol': 1e-7})
    return sol.x if sol.fun <= grid[i, j] else arg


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
    x = _best_scales(table, sig_c, sig_u)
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
            _, (a, b, c, d) = _hinf_peak(d1 / sig, d2, g, 1.2 * peak0)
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
    by sigma_i; ``hinf``: each mode's 7-state controller by ZOH (see ``cd_design.dk``). Modes
    in the order of ``result.sigma``.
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
    vals = _imc_peaks(grid, np.repeat(x, grid.size, axis=0), theta, tau, weights, omega)
    j = int(np.argmin(vals))
    sol = minimize_scalar(lambda ll: float(_imc_peaks(np.array([ll]), x, theta, tau, weights,
                                                      omega)[0]),
                          bounds=(grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]),
                          method='bounded', options={'xatol': 1e-6})
    lam = float(np.exp(sol.x))
    return lam, controller_response(imc_parameters('pi', lam, theta, tau), omega, sig)


@dataclass(frozen=True, eq=False)
class EpsilonSweep:
    """
    mu against epsilon: the best shared-scale mu for every possible set of controlled modes.

    Entry j: epsilon[j] = sigma_(j+2) (0 for the last), which controls exactly the
    n_controlled[j] = j + 1 largest modes; mu[j], d1[j], d2[j] from the scale table.
    """

    epsilon: np.ndarray
    n_controlled: np.ndarray
    mu: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    sigma: np.ndarray
    controller: str
    include_uncontrolled: bool


def mu_against_epsilon(sigma: np.ndarray, theta_s: float, tau_s: float, weights: Weights,
                       controller: str = 'imc_pi', include_uncontrolled: bool = True,
                       table: Optional[ScaleTable] = None) -> EpsilonSweep:
    """Return the :class:`EpsilonSweep` of the singular values ``sigma`` (tool to pick epsilon)."""
    sig = np.sort(np.asarray(sigma, dtype=float))[::-1]
    sig = sig[sig > 0]
    table = scale_table(theta_s, tau_s, weights, controller) if table is None else table
    n = sig.size
    log_d1 = np.linspace(table.log_e[0] + np.log(sig[-1]), table.log_e[-1] + np.log(sig[0]),
                         321)
    best = np.full(n, np.inf)
    arg = np.zeros((n, 2))
    for ld in table.log_d2:
        vals = table(log_d1[:, None] - np.log(sig)[None, :], ld)  # (N1, n)
        running = np.maximum.accumulate(vals, axis=1)             # modes 1..k controlled
        if include_uncontrolled:
            nxt = np.append(sig[1:], 0.0)
            unc = nxt[None, :] * np.exp(ld - log_d1)[:, None] * table.w_o_p_peak
            running = np.maximum(running, unc)
        j = np.argmin(running, axis=0)
        value = running[j, np.arange(n)]
        better = value < best
        best[better] = value[better]
        arg[better] = np.stack([log_d1[j], np.full(n, ld)], axis=1)[better]
    step = log_d1[1] - log_d1[0]
    for k in range(n):  # refine d1 between the neighbouring grid points (d2 kept)
        sig_next = float(sig[k + 1]) if (include_uncontrolled and k + 1 < n) else 0.0
        sol = minimize_scalar(
            lambda l1: _objective(table, np.array([l1, arg[k, 1]]), sig[:k + 1], sig_next),
            bounds=(arg[k, 0] - step, arg[k, 0] + step), method='bounded',
            options={'xatol': 1e-5})
        if sol.fun < best[k]:
            best[k], arg[k, 0] = sol.fun, sol.x
    return EpsilonSweep(np.append(sig[1:], 0.0), np.arange(1, n + 1), best, np.exp(arg[:, 0]),
                        np.exp(arg[:, 1]), sig, table.controller, include_uncontrolled)
