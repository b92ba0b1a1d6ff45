"""
The scale table of the full-block design, seed section 5.4: g(e, d2) and the best shared scales.

With scales D = diag(d1 I, d2 I, I) shared by all modes (:mod:`cd_design.full_block`; Corollary
5, eq. 32) and k_i = k / sigma_i, mode i sees the effective scale e_i = d1 / sigma_i. So

    g(e, d2) = min over the mode controller of
               sup_omega sigma_max(diag(e, d2, 1) M_1 diag(1/e, 1/d2, 1))

is tabulated once over log e and log d2 (:func:`scale_table`), and then for any (d1, d2) and any
set of modes the objective is max_i g(d1 / sigma_i, d2) (:func:`shared_scale_objective`, with the
uncontrolled modes' term; minimized by :func:`best_shared_scales`), which makes the epsilon sweep
(every possible set of controlled modes, :mod:`cd_design.full_block_sweep`) nearly free.
``imc_pi``: the per-mode minimum over the IMC lambda (vectorized golden section in log lambda over
all table points; :func:`imc_peaks`). ``hinf``: the per-mode H-inf optimum with constant scales
(one sb10ad bisection per table point, :func:`hinf_peak`; the paper's full-order design),
evaluated, like the seed, on its design model (3rd-order Pade): its exact-delay peak is far higher
(``FullBlockResult.mu_exact``; the reason is in ``cd_design.dk``). sigma_max of the scaled 3 x 3
matrices comes from the invariants of M (|m_jk|^2, squared 2 x 2 minors, |det M|^2;
:mod:`cd_design.sigma3`), so a new scaling costs one matrix product. Times in seconds, s in rad/s.
"""

from dataclasses import dataclass
from functools import cached_property
import time
from typing import Any, Optional, Tuple

from cd_core.lti import Lti
from cd_core.weights import Weights
from cd_design.dfit import DFit
from cd_design.frequency_grid import seed_scaled_grid
from cd_design.generalized_plant import scaled_plant, siso_generalized_plant
from cd_design.golden import golden_section
from cd_design.hinf import hinf_synthesis
from cd_design.mu import closed_loop_from_responses, fopdt_response
from cd_design.sigma3 import invariants, scaled_sigma_max
from cd_design.tuning import lambda_search_range
import numpy as np
from scipy.interpolate import RegularGridInterpolator
from scipy.optimize import minimize

__all__ = ['CONTROLLERS', 'ScaleTable', 'best_shared_scales', 'hinf_peak', 'imc_peaks',
           'scale_table', 'shared_scale_objective']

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


def imc_peaks(log_lam: np.ndarray, x: np.ndarray, theta: float, tau: float, weights: Weights,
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
        return np.concatenate([imc_peaks(ll[j:j + chunk], x[j:j + chunk], theta, tau, weights,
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


def hinf_peak(e: float, d2: float, g: Any, upper: float) -> Tuple[float, Lti]:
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
                peak[i, j] = hinf_peak(np.exp(le), np.exp(ld), g, upper)[0]
                upper = 1.2 * peak[i, j]
            upper = 1.2 * peak[i, 0]
        lam = np.full_like(peak, np.nan)
    else:
        raise ValueError(f"controller '{controller}' is unknown (use one of {CONTROLLERS})")
    s = 1j * omega
    w_o_p = float(np.max(np.abs(weights.w_o(s) / (tau_s * s + 1.0))))
    return ScaleTable(log_e, log_d2, peak, lam, controller, w_o_p, time.perf_counter() - start,
                      float(theta_s), float(tau_s))


def shared_scale_objective(table: ScaleTable, x: np.ndarray, sigma_c: np.ndarray,
                           sigma_u: float) -> float:
    """Return max_i g(d1 / sigma_i, d2) (+ the uncontrolled term) at x = (log d1, log d2)."""
    value = float(np.max(table(x[0] - np.log(sigma_c), x[1])))
    if sigma_u > 0:
        value = max(value, sigma_u * np.exp(x[1] - x[0]) * table.w_o_p_peak)
    return value


def best_shared_scales(table: ScaleTable, sigma_c: np.ndarray, sigma_u: float) -> np.ndarray:
    """Return (log d1, log d2) minimizing the shared-scale objective: grid, then Nelder-Mead."""
    log_d1 = np.linspace(table.log_e[0] + np.log(sigma_c.min()),
                         table.log_e[-1] + np.log(sigma_c.max()), 161)
    grid = np.array([[shared_scale_objective(table, np.array([l1, ld]), sigma_c, sigma_u)
                      for l1 in log_d1] for ld in table.log_d2])
    i, j = np.unravel_index(np.argmin(grid), grid.shape)
    arg = np.array([log_d1[j], table.log_d2[i]])
    sol = minimize(lambda x: shared_scale_objective(table, x, sigma_c, sigma_u), arg,
                   method='Nelder-Mead', options={'xatol': 1e-4, 'fatol': 1e-7})
    return sol.x if sol.fun <= grid[i, j] else arg
