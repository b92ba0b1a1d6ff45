"""
The IMC lambda choices on the exact sampled-data bound (:mod:`cd_design.harmonic`).

The checks that guard the loop use the bound that holds for every stable LTI perturbation of
the continuous weights: :func:`exact_rs_peak` (the live gate of a retune),
:func:`exact_fastest_robust_lambda` (the smallest lambda whose robust-stability bound is 1,
eq. 35) and :func:`exact_mu_optimal_lambda` (the lambda minimizing the robust-performance
bound, section 4.2), all with the scanner's MD/CD filter in the loop when ``estimator_alpha``
< 1. Each lambda is first checked for nominal stability (the closed-loop poles
of :mod:`cd_design.sampled`); the searches are those of :mod:`cd_design.tuning` (a coarse log
grid evaluated at once, then Brent). Times in seconds, frequencies in rad/s.
"""

from typing import Dict, List, Optional, Tuple

from cd_core.lti import Lti
from cd_core.weights import Weights
from cd_design.frequency_grid import Peak, plant_frequency_grid
from cd_design.harmonic import harmonic_peaks
from cd_design.sampled import SampledPlant, spectral_radii
from cd_design.sampled_tuning import imc_discrete_controller, sampled_nominal_lambda_limit
from cd_design.tuning import first_negative
import numpy as np

#: Every how many grid points the lambda searches evaluate (:func:`_search_grid`).
_SEARCH_STRIDE = 4

__all__ = ['exact_fastest_robust_lambda', 'exact_mu_optimal_lambda', 'exact_peaks',
           'exact_rs_peak']


def _grid(plant: SampledPlant, omega_rad_s: Optional[np.ndarray]) -> np.ndarray:
    if omega_rad_s is None:
        return plant_frequency_grid(plant.theta_s, plant.tau_s, plant.sample_time_s)
    return np.asarray(omega_rad_s, dtype=float)


def _search_grid(omega: np.ndarray) -> np.ndarray:
    """
    Return every 4th point of the grid and its last: the grid of the lambda searches.

    The peak is refined between grid neighbours, so a coarser bracket finds the same peak (to
    1e-13 on the paper machine) at a quarter of the frequencies; the design reports the peaks
    of its lambda on the whole grid.
    """
    coarse = omega[::_SEARCH_STRIDE]
    return coarse if coarse[-1] == omega[-1] else np.append(coarse, omega[-1])


def exact_peaks(lambdas_s: np.ndarray, plant: SampledPlant, weights: Weights, form: str,
                performance: bool, omega_rad_s: Optional[np.ndarray] = None) -> List[Peak]:
    """
    Return the exact-bound peaks of the IMC loops of many lambdas (inf: nominally unstable).

    A lambda that is not finite and positive, or whose controller is not finite, counts as
    unstable.
    """
    lambdas = np.atleast_1d(np.asarray(lambdas_s, dtype=float))
    inf = Peak(float('inf'), float('nan'), False)
    out = [inf] * lambdas.size
    candidates: List[Tuple[int, Lti]] = []
    with np.errstate(over='ignore', divide='ignore', invalid='ignore'):
        for i, lam in enumerate(lambdas):
            if np.isfinite(lam) and lam > 0:
                controller = imc_discrete_controller(form, float(lam), plant.theta_s,
                                                     plant.tau_s, plant.sample_time_s)
                if all(np.all(np.isfinite(m)) for m in controller):
                    candidates.append((i, controller))
    if not candidates:
        return out
    radii = spectral_radii(plant, [c for _, c in candidates])
    stable = [pair for pair, radius in zip(candidates, radii) if radius < 1.0]
    if stable:
        peaks = harmonic_peaks(plant, [c for _, c in stable], weights, _grid(plant, omega_rad_s),
                               performance)
        for (i, _), peak in zip(stable, peaks):
            out[i] = peak
    return out


def exact_rs_peak(lambda_s: float, theta_s: float, tau_s: float, sample_time_s: float,
                  weights: Weights, form: str = 'pi',
                  omega_rad_s: Optional[np.ndarray] = None, estimator_alpha: float = 1.0) -> float:
    """Return the exact-bound robust-stability peak at ``lambda_s`` (inf if unstable)."""
    plant = SampledPlant(theta_s, tau_s, sample_time_s, estimator_alpha)
    return exact_peaks(np.array([lambda_s]), plant, weights, form, False, omega_rad_s)[0].value


def _lambda_range(plant: SampledPlant, form: str) -> Tuple[float, float]:
    low = sampled_nominal_lambda_limit(plant.theta_s, plant.tau_s, plant.sample_time_s, form,
                                       estimator_alpha=plant.estimator_alpha)
    return low * (1.0 + 1e-3), 100.0 * (plant.theta_s + plant.tau_s + plant.sample_time_s)


def exact_fastest_robust_lambda(theta_s: float, tau_s: float, sample_time_s: float,
                                weights: Weights, form: str = 'pi',
                                omega_rad_s: Optional[np.ndarray] = None,
                                start_s: Optional[float] = None, n_coarse: int = 24,
                                estimator_alpha: float = 1.0) -> float:
    """
    Return the smallest lambda (s) whose exact robust-stability bound peak is 1 (eq. 35).

    ``start_s``: a lambda not above it (the constant-hold limit: the exact bound is above the
    constant-hold mu, so its limit is not below). From there a step of log mu in log lambda
    (mu falls about as 1 / lambda) brackets the limit, then Brent's method on log mu; without a
    start, the log-grid scan of :func:`cd_design.tuning.first_negative`.
    """
    from scipy.optimize import brentq  # design time only
    plant = SampledPlant(theta_s, tau_s, sample_time_s, estimator_alpha)
    omega = _search_grid(_grid(plant, omega_rad_s))
    low, high = _lambda_range(plant, form)

    def excess(log_lambdas: np.ndarray) -> np.ndarray:
        peaks = exact_peaks(np.exp(log_lambdas), plant, weights, form, False, omega)
        return np.array([p.value - 1.0 for p in peaks])

    none = ('no lambda in the searched range is robustly stable on the exact sampled-data '
            'bound: reduce the uncertainty weights or the sample time')
    start_excess = -1.0 if start_s is None else float(excess(np.log([start_s]))[0])
    if start_s is None or not start_excess >= 0:
        return first_negative(excess, low, high, n_coarse, 1e-7, none)
    seen: Dict[float, float] = {float(np.log(start_s)): float(np.log1p(start_excess))}

    def log_mu(g: float) -> float:
        if g not in seen:  # Brent asks for the bracket's ends again
            seen[g] = float(np.log1p(excess(np.array([g]))[0]))
        return seen[g]

    # mu falls about as 1 / lambda there: step log lambda by log mu (and a little more).
    lo = float(np.log(start_s))
    value = log_mu(lo)
    hi = lo + value + 1e-4
    while log_mu(hi) >= 0:
        lo, hi = hi, hi + max(2.0 * (hi - lo), 1e-3)
        if hi > np.log(high):
            raise ValueError(none)
    return float(np.exp(brentq(log_mu, lo, hi, xtol=1e-9)))


def exact_mu_optimal_lambda(theta_s: float, tau_s: float, sample_time_s: float,
                            weights: Weights, form: str = 'pi',
                            omega_rad_s: Optional[np.ndarray] = None,
                            guess_s: Optional[float] = None, n_coarse: int = 12,
                            xtol: float = 1e-3, estimator_alpha: float = 1.0
                            ) -> Tuple[float, Peak, bool]:
    """
    Return the lambda (s) minimizing the exact robust-performance bound, its peak, at_bound.

    A bounded Brent search on log lambda (``xtol``: 1e-3 is 0.1 % of lambda; mu is flat
    there) within a factor 1.15 of ``guess_s`` (the continuous mu-optimal lambda), moved while
    the optimum sits at its edge; without a guess, between the neighbours of the best point of
    a coarse log grid. ``at_bound`` when the optimum is at the end of the searched range.
    """
    from scipy.optimize import minimize_scalar  # design time only
    plant = SampledPlant(theta_s, tau_s, sample_time_s, estimator_alpha)
    omega = _search_grid(_grid(plant, omega_rad_s))
    low, high = np.log(_lambda_range(plant, form))
    cache: Dict[float, Peak] = {}

    def peaks(log_lambdas: np.ndarray) -> List[Peak]:
        new = [float(g) for g in log_lambdas if float(g) not in cache]
        if new:
            cache.update(zip(new, exact_peaks(np.exp(new), plant, weights, form, True, omega)))
        return [cache[float(g)] for g in log_lambdas]

    def search(lo: float, hi: float) -> float:
        found = minimize_scalar(lambda g: peaks(np.array([g]))[0].value, bounds=(lo, hi),
                                method='bounded', options={'xatol': xtol})
        return float(found.x)

    if guess_s is None:
        grid = np.linspace(low, high, int(n_coarse))
        i = int(np.argmin([p.value for p in peaks(grid)]))
        search(grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)])
    else:
        centre, half = float(np.log(guess_s)), float(np.log(1.15))
        for _ in range(8):
            lo, hi = max(centre - half, low), min(centre + half, high)
            best = search(lo, hi)
            if not ((best - lo < 2 * xtol and lo > low) or (hi - best < 2 * xtol and hi < high)):
                break
            centre = best
    best = min(cache, key=lambda g: cache[g].value)
    at_bound = bool(np.isclose(best, low, atol=2 * xtol) or np.isclose(best, high, atol=2 * xtol))
    return float(np.exp(best)), cache[best], at_bound
