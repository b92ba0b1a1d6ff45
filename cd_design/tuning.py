"""
Choice of the IMC tuning parameter lambda, seed section 4.1-4.3 (eq. 29-31, 35, 36-37).

Corollary 8: with the SVD controller (14) and multiplicative input/output uncertainty the
multivariable mu is the largest per-mode mu, and for the IMC controllers of a FOPDT p(s) the
loop L_i = sigma_i p k_i of every controlled mode is the same function of lambda and theta
(exp(-theta s)/(lambda s) for PI), whatever sigma_i. M_i depends on sigma_i only through
D_sigma M_1 D_sigma^-1 with D_sigma = diag(1/sigma_i, 1, 1), a D-scaling that mu ignores; so one
SISO problem (sigma = 1) serves all modes, and one lambda.

This is the paper's continuous analysis. Its frequency grid follows the plant
(:func:`cd_design.frequency_grid.plant_frequency_grid`: from 3 decades under 1 / (theta + tau)
to 2 decades over 1 / min(theta, tau)), and its peaks are refined between grid points, with a
flag when a peak lies at a grid end (:func:`imc_peaks`). Two choices of lambda are offered:

- :func:`mu_optimal_lambda`: minimize over lambda the peak over frequency of the
  robust-performance mu (section 5.3: lambda = 8.26 min, mu = 1.028 for the paper machine);
  a coarse log grid (all its lambdas in one vectorized evaluation), then a bracketed parabolic
  search on log lambda around the best grid point (:func:`cd_design.golden.batched_minimum`: a
  few lambdas per evaluation), of the refined peak, each mu curve warm-started from the D-scales
  of the nearest lambda already evaluated (:class:`PeakSearch`, shared with the sampled
  analysis).
- :func:`fastest_robust_lambda`: the smallest lambda whose refined robust-stability mu peak (top-
  left 2 x 2 block of M) is below one, eq. (35): a log-grid scan (every grid lambda at once),
  then a bracketed root finder (:func:`first_negative`, shared with the sampled analysis).

Both search only nominally stable lambdas (lambda above :func:`nominal_lambda_limit`): mu is a
robustness test only for a nominally stable loop. Times in seconds, frequencies in rad/s.
"""

from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Callable, Dict, List, Optional, Sequence, Tuple, Union

from cd_core.weights import Weights
from cd_design.frequency_grid import mu_peaks, Peak, plant_frequency_grid, refine_mu_peaks
from cd_design.frequency_grid import refined_peaks
from cd_design.golden import batched_minimum, bracketed_root
from cd_design.mu import closed_loop_from_responses, fopdt_response, mu_curve, MuCurve
from cd_design.mu import mode_closed_loop, robust_stability_mu
from cd_design.siso import controller_response, imc_parameters, loop_response
import numpy as np

#: Maps frequencies (K, P) rad/s to the closed loops M (K, P, 3, 3) of K lambdas.
ClosedLoops = Callable[[np.ndarray], np.ndarray]

__all__ = ['ClosedLoops', 'LambdaSearch', 'PeakSearch', 'fastest_robust_lambda', 'first_negative',
           'imc_closed_loop', 'imc_closed_loops', 'imc_mu_curve', 'imc_peaks',
           'lambda_search_range', 'mu_optimal_lambda', 'nominal_lambda_limit', 'rs_peaks',
           'robust_stability_peak', 'rs_peak']


def _grid(theta_s: float, tau_s: float, omega_rad_s: Optional[np.ndarray]) -> np.ndarray:
    """Return ``omega_rad_s``, or the continuous grid of the plant when it is None."""
    if omega_rad_s is None:
        return plant_frequency_grid(theta_s, tau_s)
    return np.asarray(omega_rad_s, dtype=float)


def imc_closed_loops(lambdas_s: Union[Sequence[float], np.ndarray], theta_s: float,
                     tau_s: float, weights: Weights, form: str = 'pi') -> ClosedLoops:
    """
    Return the closed loops of the IMC controllers of K lambdas (sigma = 1) as a function.

    The function maps frequencies (K, P) rad/s, row k for ``lambdas_s[k]``, to M (K, P, 3, 3)
    of :func:`cd_design.mu.closed_loop_from_responses` with p(s) of eq. (28).
    """
    params = [imc_parameters(form, lam, theta_s, tau_s) for lam in lambdas_s]

    def loops(omega_rad_s: np.ndarray) -> np.ndarray:
        omega = np.asarray(omega_rad_s, dtype=float).reshape(len(params), -1)
        s = 1j * omega
        k = np.stack([controller_response(p, w) for p, w in zip(params, omega)])
        return closed_loop_from_responses(fopdt_response(theta_s, tau_s, s), k, 1.0,
                                          *weights.evaluate(s))

    return loops


def imc_closed_loop(lambda_s: float, theta_s: float, tau_s: float, weights: Weights,
                    form: str = 'pi', omega_rad_s: Optional[np.ndarray] = None,
                    sigma: float = 1.0) -> np.ndarray:
    """Return M_i(j omega) (N, 3, 3) of the IMC controller of mode sigma_i (plant grid)."""
    omega = _grid(theta_s, tau_s, omega_rad_s)
    params = imc_parameters(form, lambda_s, theta_s, tau_s)
    k = controller_response(params, omega, sigma)
    return mode_closed_loop(omega, k, sigma, theta_s, tau_s, weights)


def _scalar_root(func: Callable[[float], float], lo: float, hi: float, xtol: float) -> float:
    """Return the root in [lo, hi] of a scalar ``func`` that is >= 0 at lo and < 0 at hi."""
    from scipy.optimize import brentq  # a scalar root: nothing to batch, Brent's method
    return float(brentq(func, lo, hi, xtol=xtol))


def _phase_margin(form: str, lambda_s: float, theta_s: float, tau_s: float) -> float:
    """Return the phase margin (rad) of the IMC loop L at its single gain crossover."""
    params = imc_parameters(form, lambda_s, theta_s, tau_s)

    def log_gain(log_w: float) -> float:
        return float(np.log(np.abs(loop_response(params, np.array([np.exp(log_w)]))[0])))

    lo, hi = np.log(1e-6 / lambda_s), np.log(1e6 / lambda_s)
    w_c = np.exp(_scalar_root(log_gain, lo, hi, 1e-12))
    return float(np.angle(loop_response(params, np.array([w_c]))[0] * np.exp(1j * theta_s * w_c))
                 - theta_s * w_c + np.pi)


@lru_cache(maxsize=64)
def nominal_lambda_limit(theta_s: float, tau_s: float, form: str = 'pi') -> float:
    """
    Return the lambda (s) below which the nominal IMC loop is unstable.

    PI: L = exp(-theta s)/(lambda s) has phase margin pi/2 - theta/lambda, so lambda > 2 theta/pi.
    PID: the root of the phase margin in lambda (gain and phase of L both fall with frequency, so
    a positive phase margin at the single gain crossover is nominal stability). Cached: every
    lambda the searches evaluate is checked against it.
    """
    imc_parameters(form, 1.0, theta_s, tau_s)  # validates form, theta and tau
    if theta_s == 0.0:
        return 0.0
    if form == 'pi':
        return 2.0 * theta_s / np.pi
    lo, hi = 1e-4 * theta_s, 1e2 * theta_s
    if _phase_margin(form, lo, theta_s, tau_s) > 0:
        return 0.0  # e.g. the IMC-PID of eq. (29): |L| tends to 1/2 < 1 above 1/theta
    return _scalar_root(lambda lam: -_phase_margin(form, lam, theta_s, tau_s), lo, hi,
                        1e-10 * theta_s)


def imc_mu_curve(lambda_s: float, theta_s: float, tau_s: float, weights: Weights,
                 form: str = 'pi', omega_rad_s: Optional[np.ndarray] = None,
                 log_d0: Optional[np.ndarray] = None) -> MuCurve:
    """Return the robust-performance mu curve (grid maximum as ``peak``) at ``lambda_s``."""
    omega = _grid(theta_s, tau_s, omega_rad_s)
    m = imc_closed_loop(lambda_s, theta_s, tau_s, weights, form, omega)
    return mu_curve(omega, m, log_d0)


def imc_peaks(lambda_s: float, theta_s: float, tau_s: float, weights: Weights,
              form: str = 'pi', omega_rad_s: Optional[np.ndarray] = None,
              curve: Optional[MuCurve] = None) -> Tuple[Peak, Peak]:
    """
    Return the refined robust-performance and robust-stability mu peaks at ``lambda_s``.

    Each is refined between the grid neighbours of its grid maximum and flagged when that
    maximum is at a grid end (:func:`cd_design.frequency_grid.refined_peaks`). ``curve``: the
    robust-performance curve on the same grid, when already computed (its D-scales start the
    refinement).
    """
    omega = _grid(theta_s, tau_s, omega_rad_s)
    loops = imc_closed_loops([lambda_s], theta_s, tau_s, weights, form)
    if curve is None:
        rp = mu_peaks(loops, omega, 1)[0][0]
    else:
        rp = refine_mu_peaks(loops, omega, curve.mu[None], np.log(curve.d_scales[None, :, :2]))[0]
    return rp, rs_peaks(loops, omega, 1)[0]


def rs_peaks(closed_loops: ClosedLoops, omega_rad_s: np.ndarray, n_loops: int) -> List[Peak]:
    """Return the refined robust-stability mu peaks of K closed loops (no check of stability)."""
    omega = np.asarray(omega_rad_s, dtype=float)

    def at(w: np.ndarray) -> np.ndarray:
        return robust_stability_mu(closed_loops(w))

    return refined_peaks(at(np.broadcast_to(omega, (int(n_loops), omega.size))), omega, at)


def rs_peak(lambda_s: float, theta_s: float, tau_s: float, weights: Weights, form: str = 'pi',
            omega_rad_s: Optional[np.ndarray] = None) -> Peak:
    """Return the refined robust-stability mu peak at ``lambda_s`` (no check of stability)."""
    omega = _grid(theta_s, tau_s, omega_rad_s)
    return rs_peaks(imc_closed_loops([lambda_s], theta_s, tau_s, weights, form), omega, 1)[0]


def _rs_excess(lambdas_s: np.ndarray, theta_s: float, tau_s: float, weights: Weights,
               form: str, omega: np.ndarray) -> np.ndarray:
    """Return the refined robust-stability peaks minus 1 of many lambdas, inf if unstable."""
    lambdas = np.asarray(lambdas_s, dtype=float)
    out = np.full(lambdas.shape, np.inf)
    ok = np.isfinite(lambdas) & (lambdas > 0)
    ok[ok] = lambdas[ok] > nominal_lambda_limit(theta_s, tau_s, form)
    if np.any(ok):
        loops = imc_closed_loops(lambdas[ok], theta_s, tau_s, weights, form)
        out[ok] = [p.value - 1.0 for p in rs_peaks(loops, omega, int(np.count_nonzero(ok)))]
    return out


def robust_stability_peak(lambda_s: float, theta_s: float, tau_s: float, weights: Weights,
                          form: str = 'pi', omega_rad_s: Optional[np.ndarray] = None) -> float:
    """
    Return the refined peak over frequency of the robust-stability mu at ``lambda_s`` (eq. 35).

    Returns inf when the nominal loop is unstable (lambda at or below the nominal limit), since
    no uncertainty is then tolerated. Closed form per frequency.
    """
    omega = _grid(theta_s, tau_s, omega_rad_s)
    return float(_rs_excess(np.array([lambda_s]), theta_s, tau_s, weights, form, omega)[0]) + 1.0


def lambda_search_range(theta_s: float, tau_s: float, form: str = 'pi') -> Tuple[float, float]:
    """
    Return the lambda range searched (s): 1.001 x the nominal limit to 100 (theta + tau).

    The low end is at least 1e-3 (theta + tau) (a dead time of 0 has no limit).
    """
    low = nominal_lambda_limit(theta_s, tau_s, form)
    floor = 1e-3 * (theta_s + tau_s)
    return max(low * (1.0 + 1e-3), floor), 100.0 * (theta_s + tau_s)


def first_negative(excess: Callable[[np.ndarray], np.ndarray], low_s: float, high_s: float,
                   n_coarse: int, xtol: float, none_negative: str,
                   bands: Optional[str] = None) -> float:
    """
    Return the smallest lambda (s) of [low_s, high_s] where ``excess(log lambda)`` turns < 0.

    ``excess`` maps an array of log lambdas to their values, all at once. A log grid of
    ``n_coarse`` points (one call) brackets the first negative value, then
    :func:`cd_design.golden.bracketed_root` finds the root (``xtol`` in log lambda), a few
    lambdas per call; the grid's low end when ``excess`` is negative there already. Used for
    the fastest robustly stable lambda of the analyses (eq. 35) and the sampled nominal limit.

    Raises
    ------
    ValueError
        ``none_negative`` when no grid point is negative; ``bands`` (if given) when a grid point
        above the first negative one is not negative.

    """
    grid = np.linspace(np.log(low_s), np.log(high_s), int(n_coarse))
    values = np.asarray(excess(grid), dtype=float)
    negative = values < 0
    if not np.any(negative):
        raise ValueError(none_negative)
    j = int(np.flatnonzero(negative)[0])
    if bands is not None and not np.all(negative[j:]):
        raise ValueError(bands)
    if j == 0:
        return float(np.exp(grid[0]))
    return float(np.exp(bracketed_root(excess, grid[:j + 1], values[:j + 1], xtol)))


class PeakSearch:
    """
    The mu-optimal lambda search shared by the continuous and the sampled analyses.

    Minimizes over log lambda the refined robust-performance mu peak: a coarse log grid (every
    lambda of it in one vectorized evaluation), then a bracketed parabolic search around the
    best grid point (a few lambdas per evaluation), each lambda's D-scales started from the
    nearest lambda already evaluated.

    Parameters
    ----------
    loops_of : callable
        Maps lambdas (K,) in seconds to their :data:`ClosedLoops`.
    omega_rad_s : numpy.ndarray
        The frequency grid, rad/s.

    """

    def __init__(self, loops_of: Callable[[np.ndarray], ClosedLoops],
                 omega_rad_s: np.ndarray) -> None:
        """Keep the loops and the grid; nothing is evaluated yet."""
        self._loops_of, self._omega = loops_of, np.asarray(omega_rad_s, dtype=float)
        self.cache: Dict[float, Tuple[Peak, np.ndarray]] = {}

    def peaks(self, log_lambdas: np.ndarray) -> np.ndarray:
        """Return the refined peaks at ``log_lambdas``, evaluating those not yet done at once."""
        new = [float(g) for g in dict.fromkeys(np.atleast_1d(log_lambdas).tolist())
               if float(g) not in self.cache]
        if new:
            warm = None
            if self.cache:
                warm = np.stack([self.cache[min(self.cache, key=lambda k: abs(k - g))][1]
                                 for g in new])
            found, log_d = mu_peaks(self._loops_of(np.exp(new)), self._omega, len(new), warm)
            self.cache.update(zip(new, zip(found, log_d)))
        return np.array([self.cache[float(g)][0].value for g in np.atleast_1d(log_lambdas)])

    def minimize(self, low_s: float, high_s: float, n_coarse: int,
                 xtol: float) -> Tuple[float, Peak, np.ndarray, bool]:
        """
        Return lambda* (s), its peak, its grid log D and whether it is at the range's edge.

        ``xtol``: the tolerance in log lambda (:func:`cd_design.golden.batched_minimum` from
        the coarse grid: a few lambdas per evaluation).
        """
        grid = np.linspace(np.log(low_s), np.log(high_s), int(n_coarse))
        best = batched_minimum(self.peaks, grid, self.peaks(grid), xtol)[0]
        at_bound = bool(np.isclose(best, grid[0], atol=2 * xtol)
                        or np.isclose(best, grid[-1], atol=2 * xtol))
        peak, log_d = self.cache[best]
        return float(np.exp(best)), peak, log_d, at_bound


@dataclass(frozen=True, eq=False)
class LambdaSearch:
    """
    The result of a lambda search.

    Attributes
    ----------
    lambda_s : float
        The chosen lambda, seconds.
    mu_peak : float
        Refined peak over frequency of the robust-performance mu at ``lambda_s``.
    n_evaluations : int
        Mu curves computed.
    bounds_s : tuple of float
        The lambda interval searched, seconds.
    at_bound : bool
        True when the optimum lies on the edge of the searched interval.
    peak : Peak
        The refined robust-performance peak (value ``mu_peak``, its frequency, the grid-end flag).
    curve_of : callable
        Returns the whole robust-performance mu curve at ``lambda_s`` (:attr:`curve`).
    log_d : numpy.ndarray or None
        log(d1, d2) of the mu curve at ``lambda_s`` on the grid, (N, 2): a warm start for the
        curve of a neighbouring lambda.

    """

    lambda_s: float
    mu_peak: float
    n_evaluations: int
    bounds_s: Tuple[float, float]
    at_bound: bool
    peak: Peak
    curve_of: Callable[[], MuCurve]
    log_d: Optional[np.ndarray] = None

    @cached_property
    def curve(self) -> MuCurve:
        """
        Return the robust-performance mu curve at ``lambda_s`` (its ``peak``: the grid max).

        Computed on first use: the search itself needs only the peaks.
        """
        return self.curve_of()


def mu_optimal_lambda(theta_s: float, tau_s: float, weights: Weights, form: str = 'pi',
                      omega_rad_s: Optional[np.ndarray] = None, n_coarse: int = 16,
                      xtol: float = 1e-5) -> LambdaSearch:
    """
    Return the lambda minimizing the peak robust-performance mu (section 4.2, 5.3).

    Parameters
    ----------
    theta_s, tau_s : float
        Dead time and time constant of p(s), seconds.
    weights : Weights
        The weights of eq. (46)-(48).
    form : str
        ``pi`` or ``pid``.
    omega_rad_s : array_like, optional
        Frequency grid (rad/s); default the plant's 400-point continuous grid
        (:func:`cd_design.frequency_grid.plant_frequency_grid`).
    n_coarse : int
        Points of the coarse log-lambda grid.
    xtol : float
        Tolerance of the search in log(lambda) (relative tolerance in lambda).

    Notes
    -----
    The search minimizes the refined peak: the grid maximum alone is not smooth enough in lambda
    (on the plant's 400-point grid it moved lambda* of the paper machine from 495.90 s to
    496.01 s).

    """
    omega = _grid(theta_s, tau_s, omega_rad_s)
    low, high = lambda_search_range(theta_s, tau_s, form)
    search = PeakSearch(lambda lams: imc_closed_loops(lams, theta_s, tau_s, weights, form), omega)
    lambda_s, peak, log_d, at_bound = search.minimize(low, high, n_coarse, xtol)
    return LambdaSearch(lambda_s=lambda_s, mu_peak=peak.value,
                        n_evaluations=len(search.cache), bounds_s=(low, high), at_bound=at_bound,
                        peak=peak, curve_of=lambda: imc_mu_curve(lambda_s, theta_s, tau_s,
                                                                 weights, form, omega, log_d),
                        log_d=log_d)


def fastest_robust_lambda(theta_s: float, tau_s: float, weights: Weights, form: str = 'pi',
                          omega_rad_s: Optional[np.ndarray] = None, n_coarse: int = 16,
                          rtol: float = 1e-9) -> float:
    """
    Return the smallest lambda (s) whose refined robust-stability mu peak is 1, eq. (35).

    Above it (up to the next grid point at least) the peak is below 1. Raises ValueError when
    no lambda in the search range is robustly stable.
    """
    omega = _grid(theta_s, tau_s, omega_rad_s)
    low, high = lambda_search_range(theta_s, tau_s, form)
    return first_negative(
        lambda g: _rs_excess(np.exp(g), theta_s, tau_s, weights, form, omega), low, high,
        n_coarse, rtol, 'no lambda in the searched range is robustly stable: reduce the '
        'uncertainty weights')
