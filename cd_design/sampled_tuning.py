"""
Robustness and tuning of the sampled loop (issue 11): the loop the node runs, analysed as such.

:mod:`cd_design.sampled` gives the sampled plant, the exact closed-loop poles and M(e^{j omega T});
here are the checks built on them:

- :func:`analyse_sampled_loop`: nominal stability (spectral radius of the closed loop), the
  robust-performance and robust-stability mu peaks up to Nyquist on the plant's grid
  (:func:`cd_design.frequency_grid.plant_frequency_grid`, shared with the continuous analysis),
  each peak refined between its grid neighbours (:func:`cd_design.frequency_grid.refined_peaks`),
  and a flag when a peak lies at an end of the grid (it then may miss the worst frequency).
- :func:`sampled_nominal_lambda_limit`: the smallest IMC lambda whose sampled loop is stable
  (86.3 s for the paper machine at T = 20 s, against 2 theta / pi = 76.4 s for the continuous
  loop).
- :func:`sampled_mu_optimal_lambda` and :func:`sampled_fastest_robust_lambda`: the section 4.2
  choices of lambda, made on the sampled loop (the searches of :mod:`cd_design.tuning`, each
  coarse grid evaluated at once through :func:`sampled_loops`, the loops of many controllers).
- :func:`sampled_rs_peak`: the robust-stability peak of one lambda, the live gate of a retune.

Times in seconds, frequencies in rad/s.
"""

from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Callable, Optional, Sequence, Tuple, Union

from cd_core.lti import Lti
from cd_core.weights import Weights
from cd_design.frequency_grid import Peak, plant_frequency_grid, refine_mu_peaks
from cd_design.mu import curve_start, mu_upper_bound, robust_stability_mu
from cd_design.sampled import sampled_closed_loops, SampledPlant, spectral_radii
from cd_design.sampled import spectral_radius
from cd_design.siso import discretize_imc, imc_parameters
from cd_design.tuning import ClosedLoops, first_negative, PeakSearch, rs_peaks
import numpy as np

__all__ = ['Peak', 'SampledAnalysis', 'analyse_sampled_loop', 'imc_discrete_controller',
           'sampled_fastest_robust_lambda', 'sampled_mu_optimal_lambda',
           'robust_stability_peak', 'sampled_nominal_lambda_limit', 'sampled_rs_peak']


@dataclass(frozen=True, eq=False)
class SampledAnalysis:
    """
    Nominal stability and mu of one sampled mode loop.

    Attributes
    ----------
    spectral_radius : float
        max |pole| of the closed loop; below 1 is nominal stability.
    omega_rad_s : numpy.ndarray
        The frequency grid, rad/s, up to Nyquist.
    mu, mu_rs : numpy.ndarray
        Robust-performance and robust-stability mu on the grid.
    d_scales : numpy.ndarray
        Optimal D-scales of the robust-performance mu, shape (N, 3).
    rp, rs : Peak
        The refined peaks (infinite when the loop is nominally unstable: mu is then no test).

    """

    spectral_radius: float
    omega_rad_s: np.ndarray
    mu: np.ndarray
    mu_rs: np.ndarray
    d_scales: np.ndarray
    rp: Peak
    rs: Peak

    @property
    def nominally_stable(self) -> bool:
        """Return True when every closed-loop pole is inside the unit circle."""
        return self.spectral_radius < 1.0


def imc_discrete_controller(form: str, lambda_s: float, theta_s: float, tau_s: float,
                            sample_time_s: float) -> Lti:
    """Return the sigma = 1 IMC controller exactly as the node runs it (step-invariant)."""
    a, b, c, d = discretize_imc(imc_parameters(form, lambda_s, theta_s, tau_s), sample_time_s)
    return Lti(a, b[:, None], c[None, :], np.array([[d]]), sample_time_s)


def _grid(plant: SampledPlant, omega_rad_s: Optional[np.ndarray]) -> np.ndarray:
    """Return ``omega_rad_s``, or the plant's sampled grid up to Nyquist when it is None."""
    if omega_rad_s is None:
        return plant_frequency_grid(plant.theta_s, plant.tau_s, plant.sample_time_s)
    return np.asarray(omega_rad_s, dtype=float)


def sampled_loops(plant: SampledPlant, controllers: Sequence[Lti],
                  weights: Weights) -> ClosedLoops:
    """Return the sampled closed loops of K controllers as a function of frequencies (K, P)."""
    controllers = list(controllers)

    def loops(omega_rad_s: np.ndarray) -> np.ndarray:
        return sampled_closed_loops(plant, controllers, weights, omega_rad_s)

    return loops


def analyse_sampled_loop(plant: SampledPlant, controller: Lti, weights: Weights,
                         omega_rad_s: Optional[np.ndarray] = None,
                         refine: bool = True,
                         log_d0: Optional[np.ndarray] = None) -> SampledAnalysis:
    """
    Return nominal stability and the mu peaks of the sampled loop of ``controller``.

    Parameters
    ----------
    plant : SampledPlant
        theta, tau and T of the mode dynamics.
    controller : Lti
        The sigma = 1 mode controller k(z) as the node runs it (any order).
    weights : Weights
        w_I, w_O, w_P of eq. (46)-(48).
    omega_rad_s : array_like, optional
        Grid up to Nyquist; default :func:`cd_design.frequency_grid.plant_frequency_grid`.
    refine : bool
        Refine both peaks between their grid neighbours (False: the grid maxima).
    log_d0 : array_like, optional
        Warm start of the D-scales, log(d1, d2) per frequency (from a neighbouring lambda).

    """
    omega = _grid(plant, omega_rad_s)
    radius = spectral_radius(plant, controller)
    loops = sampled_loops(plant, [controller], weights)
    m = loops(omega[None])
    bound = mu_upper_bound(m[0], curve_start(m)[0] if log_d0 is None else log_d0)
    mu_rs = robust_stability_mu(m[0])
    if radius >= 1.0:
        inf = Peak(float('inf'), float('nan'), False)
        return SampledAnalysis(radius, omega, bound.mu, mu_rs, bound.d_scales, inf, inf)
    if not refine:
        i, j = int(np.argmax(bound.mu)), int(np.argmax(mu_rs))
        ends = (0, omega.size - 1)
        return SampledAnalysis(radius, omega, bound.mu, mu_rs, bound.d_scales,
                               Peak(float(bound.mu[i]), float(omega[i]), i in ends),
                               Peak(float(mu_rs[j]), float(omega[j]), j in ends))
    rp = refine_mu_peaks(loops, omega, bound.mu[None], np.log(bound.d_scales[None, :, :2]))[0]
    return SampledAnalysis(radius, omega, bound.mu, mu_rs, bound.d_scales, rp,
                           rs_peaks(loops, omega, 1)[0])


def _controllers(lambdas_s: Union[Sequence[float], np.ndarray], plant: SampledPlant,
                 form: str) -> Sequence[Lti]:
    return [imc_discrete_controller(form, float(lam), plant.theta_s, plant.tau_s,
                                    plant.sample_time_s) for lam in lambdas_s]


def _rs_excess(lambdas_s: np.ndarray, plant: SampledPlant, weights: Weights, form: str,
               omega_rad_s: Optional[np.ndarray]) -> np.ndarray:
    """Return the sampled robust-stability peaks minus 1 of many lambdas, inf if unstable."""
    lambdas = np.atleast_1d(np.asarray(lambdas_s, dtype=float))
    out = np.full(lambdas.shape, np.inf)
    candidates = []
    with np.errstate(over='ignore', divide='ignore', invalid='ignore'):
        for i, lam in enumerate(lambdas):
            if not (np.isfinite(lam) and lam > 0):
                continue
            controller = _controllers([lam], plant, form)[0]
            # e.g. lambda 5e-324: gain inf, no loop to analyse
            if all(np.all(np.isfinite(m)) for m in controller):
                candidates.append((i, controller))
    radii = spectral_radii(plant, [c for _, c in candidates]) if candidates else np.zeros(0)
    stable = [pair for pair, radius in zip(candidates, radii) if radius < 1.0]
    if stable:
        omega = _grid(plant, omega_rad_s)
        loops = sampled_loops(plant, [c for _, c in stable], weights)
        peaks = rs_peaks(loops, omega, len(stable))
        out[[i for i, _ in stable]] = [p.value - 1.0 for p in peaks]
    return out


def sampled_rs_peak(lambda_s: float, theta_s: float, tau_s: float, sample_time_s: float,
                    weights: Weights, form: str = 'pi',
                    omega_rad_s: Optional[np.ndarray] = None,
                    estimator_alpha: float = 1.0) -> float:
    """Return the sampled robust-stability mu peak at ``lambda_s`` (inf if nominally unstable)."""
    plant = SampledPlant(theta_s, tau_s, sample_time_s, estimator_alpha)
    return float(_rs_excess(np.array([lambda_s]), plant, weights, form, omega_rad_s)[0]) + 1.0


def robust_stability_peak(plant: SampledPlant, controller: Lti, weights: Weights,
                          omega_rad_s: Optional[np.ndarray] = None) -> Peak:
    """Return the refined robust-stability mu peak alone (infinite if nominally unstable)."""
    omega = _grid(plant, omega_rad_s)
    if spectral_radius(plant, controller) >= 1.0:
        return Peak(float('inf'), float('nan'), False)
    return rs_peaks(sampled_loops(plant, [controller], weights), omega, 1)[0]


def _radius(lambda_s: float, plant: SampledPlant, form: str) -> float:
    controller = imc_discrete_controller(form, lambda_s, plant.theta_s, plant.tau_s,
                                         plant.sample_time_s)
    return spectral_radius(plant, controller)


@lru_cache(maxsize=64)
def sampled_nominal_lambda_limit(theta_s: float, tau_s: float, sample_time_s: float,
                                 form: str = 'pi', n_coarse: int = 48,
                                 estimator_alpha: float = 1.0) -> float:
    """
    Return the smallest lambda (s) above which the sampled IMC loop is nominally stable.

    A log grid from 1e-3 (theta + tau + T) to 100 (theta + tau + T) finds the first stable
    lambda whose next grid point is stable too, then Brent's method finds spectral radius = 1.
    Raises ValueError when no lambda of the range is stable. Returns the grid's low end when
    even that is stable (a loop with no dead time and a short sample time). Cached: a design's
    searches all start from it. ``estimator_alpha``: the scanner's MD/CD filter in the loop
    (1: none).
    """
    plant = SampledPlant(theta_s, tau_s, sample_time_s, estimator_alpha)
    scale = theta_s + tau_s + sample_time_s

    def excess(log_lambdas: np.ndarray) -> np.ndarray:
        return np.array([_radius(float(np.exp(g)), plant, form) - 1.0 for g in log_lambdas])

    return first_negative(excess, 1e-3 * scale, 1e2 * scale, n_coarse, 1e-12,
                          'no lambda in the searched range gives a stable sampled loop',
                          'the sampled loop is stable only in bands of lambda: no single limit')


@dataclass(frozen=True, eq=False)
class SampledLambda:
    """
    A lambda chosen on the sampled loop.

    Attributes
    ----------
    lambda_s : float
        The lambda, seconds.
    at_bound : bool
        True when the optimum lies at an end of the searched interval.
    analysis_of : callable
        Returns the sampled loop's analysis at that lambda (:attr:`analysis`).

    """

    lambda_s: float
    at_bound: bool
    analysis_of: Callable[[], SampledAnalysis]

    @cached_property
    def analysis(self) -> SampledAnalysis:
        """Return the sampled loop at ``lambda_s`` (computed on first use)."""
        return self.analysis_of()


def _lambda_range(theta_s: float, tau_s: float, sample_time_s: float,
                  form: str, estimator_alpha: float = 1.0) -> Tuple[float, float]:
    low = sampled_nominal_lambda_limit(theta_s, tau_s, sample_time_s, form,
                                       estimator_alpha=estimator_alpha)
    return low * (1.0 + 1e-3), 100.0 * (theta_s + tau_s + sample_time_s)


def sampled_mu_optimal_lambda(theta_s: float, tau_s: float, sample_time_s: float,
                              weights: Weights, form: str = 'pi',
                              omega_rad_s: Optional[np.ndarray] = None, n_coarse: int = 16,
                              xtol: float = 1e-5) -> SampledLambda:
    """
    Return the lambda minimizing the sampled loop's robust-performance mu peak.

    The search minimizes the refined peak (the grid maximum alone is not smooth enough in lambda:
    it moved lambda* by 0.07 %), with the D-scales warm-started from the nearest lambda done.
    """
    plant = SampledPlant(theta_s, tau_s, sample_time_s)
    low, high = _lambda_range(theta_s, tau_s, sample_time_s, form)
    omega = _grid(plant, omega_rad_s)
    search = PeakSearch(lambda lams: sampled_loops(plant, _controllers(lams, plant, form),
                                                   weights), omega)
    lambda_s, _, log_d, at_bound = search.minimize(low, high, n_coarse, xtol)
    return SampledLambda(lambda_s, at_bound, lambda: analyse_sampled_loop(
        plant, _controllers([lambda_s], plant, form)[0], weights, omega, log_d0=log_d))


def sampled_fastest_robust_lambda(theta_s: float, tau_s: float, sample_time_s: float,
                                  weights: Weights, form: str = 'pi',
                                  omega_rad_s: Optional[np.ndarray] = None,
                                  n_coarse: int = 16, estimator_alpha: float = 1.0) -> float:
    """Return the smallest lambda (s) whose sampled robust-stability mu peak is 1 (eq. 35)."""
    low, high = _lambda_range(theta_s, tau_s, sample_time_s, form, estimator_alpha)
    plant = SampledPlant(theta_s, tau_s, sample_time_s, estimator_alpha)
    omega = _grid(plant, omega_rad_s)
    return first_negative(lambda g: _rs_excess(np.exp(g), plant, weights, form, omega), low,
                          high, n_coarse, 1e-10,
                          'no lambda in the searched range is robustly stable on the sampled '
                          'loop: reduce the uncertainty weights or the sample time')
