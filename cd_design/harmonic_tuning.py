"""
The IMC lambda choices on the exact sampled-data bound (:mod:`cd_design.harmonic`).

The checks that guard the loop use the bound that holds for every stable LTI perturbation of
the continuous weights: :func:`exact_rs_peak` (the live gate of a retune),
:func:`exact_fastest_robust_lambda` (the smallest lambda whose robust-stability bound is 1,
eq. 35) and :func:`exact_mu_optimal_lambda` (the lambda minimizing the robust-performance
bound, section 4.2), all with the scanner's MD/CD filter in the loop when ``estimator_alpha``
< 1. Each lambda is first checked for nominal stability (the closed-loop poles
of :mod:`cd_design.sampled`); the searches are those of :mod:`cd_design.golden` (a few lambdas
evaluated at once per round). Times in seconds, frequencies in rad/s.
"""

from typing import Dict, List, Optional, Tuple

from cd_core.lti import Lti
from cd_core.weights import Weights
from cd_design.frequency_grid import Peak, plant_frequency_grid
from cd_design.golden import batched_minimum, bracketed_root
from cd_design.harmonic import harmonic_peaks
from cd_design.sampled import SampledPlant, spectral_radii
from cd_design.sampled_tuning import imc_discrete_controller, sampled_nominal_lambda_limit
from cd_design.tuning import first_negative
import numpy as np

#: Every how many grid points the lambda searches evaluate (:func:`_search_grid`).
_SEARCH_STRIDE = 4
#: log lambda above the start of :func:`exact_fastest_robust_lambda` evaluated at first.
_START_STEPS = np.array([0.0, 0.02, 0.05, 0.1])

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
    constant-hold mu, so its limit is not below). From there lambdas up to 10 % above it, one
    evaluation, bracket the limit (further steps, each twice as long, when they do not), then
    :func:`cd_design.golden.bracketed_root` on log mu to 1e-9 in log lambda; without a start,
    the log-grid scan of :func:`cd_design.tuning.first_negative`.
    """
    plant = SampledPlant(theta_s, tau_s, sample_time_s, estimator_alpha)
    omega = _search_grid(_grid(plant, omega_rad_s))
    low, high = _lambda_range(plant, form)

    def excess(log_lambdas: np.ndarray) -> np.ndarray:
        peaks = exact_peaks(np.exp(log_lambdas), plant, weights, form, False, omega)
        return np.array([p.value - 1.0 for p in peaks])

    none = ('no lambda in the searched range is robustly stable on the exact sampled-data '
            'bound: reduce the uncertainty weights or the sample time')
    if start_s is None:
        return first_negative(excess, low, high, n_coarse, 1e-7, none)

    def log_mu(log_lambdas: np.ndarray) -> np.ndarray:
        return np.asarray(np.log1p(excess(log_lambdas)))

    # The limit is a few per cent above the constant-hold one on the paper machine: these
    # steps bracket it in one evaluation (mu falls about as 1 / lambda there).
    x = float(np.log(start_s)) + _START_STEPS
    f = log_mu(x)
    if not f[0] >= 0:
        return first_negative(excess, low, high, n_coarse, 1e-7, none)
    while not np.any(f < 0):
        if x[-1] > np.log(high):
            raise ValueError(none)
        more = x[-1] + 2.0 * (x[-1] - x[0]) * np.array([0.5, 1.0])
        x, f = np.append(x, more), np.append(f, log_mu(more))
    return float(np.exp(bracketed_root(log_mu, x, f, 1e-9)))


def exact_mu_optimal_lambda(theta_s: float, tau_s: float, sample_time_s: float,
                            weights: Weights, form: str = 'pi',
                            omega_rad_s: Optional[np.ndarray] = None,
                            guess_s: Optional[float] = None, n_coarse: int = 12,
                            xtol: float = 1e-3, estimator_alpha: float = 1.0
                            ) -> Tuple[float, Peak, bool]:
    """
    Return the lambda (s) minimizing the exact robust-performance bound, its peak, at_bound.

    :func:`cd_design.golden.batched_minimum` on log lambda (``xtol``: 1e-3 is 0.1 % of lambda;
    mu is flat there) from five lambdas within a factor 1.15 of ``guess_s`` (the continuous
    mu-optimal lambda), the range extended while the best of them is at its end; without a
    guess, from a coarse log grid. ``at_bound`` when the optimum is at the end of the searched
    range.
    """
    plant = SampledPlant(theta_s, tau_s, sample_time_s, estimator_alpha)
    omega = _search_grid(_grid(plant, omega_rad_s))
    low, high = np.log(_lambda_range(plant, form))
    cache: Dict[float, Peak] = {}

    def peaks(log_lambdas: np.ndarray) -> np.ndarray:
        new = [float(g) for g in log_lambdas if float(g) not in cache]
        if new:
            cache.update(zip(new, exact_peaks(np.exp(new), plant, weights, form, True, omega)))
        return np.array([cache[float(g)].value for g in log_lambdas])

    if guess_s is None:
        x = np.linspace(low, high, int(n_coarse))
    else:
        half = float(np.log(1.15))
        x = np.clip(float(np.log(guess_s)) + half * np.linspace(-1.0, 1.0, 5), low, high)
        x = np.unique(x)
    f = peaks(x)
    for _ in range(16):  # move the range while its best point is at an end
        i = int(np.argmin(f))
        step = 2.0 * (x[-1] - x[-2] if i == x.size - 1 else x[0] - x[1])
        if 0 < i < x.size - 1 or step == 0.0 or not low <= x[i] + step <= high:
            break
        more = np.clip(x[i] + step * np.array([0.5, 1.0]), low, high)
        x, f = np.append(x, more), np.append(f, peaks(more))
        order = np.argsort(x)
        x, f = x[order], f[order]
    best = batched_minimum(peaks, x, f, xtol)[0]
    at_bound = bool(np.isclose(best, low, atol=2 * xtol) or np.isclose(best, high, atol=2 * xtol))
    return float(np.exp(best)), cache[best], at_bound
