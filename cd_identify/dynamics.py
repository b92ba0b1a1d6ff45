"""
Dead time and time constant from bump-test data, by separable least squares.

The sampled FOPDT p(s) = exp(-theta s)/(tau s + 1) (seed eq. 28) with a zero-order-hold input
and theta = (D + f) T, D whole and 0 <= f < 1, is exactly (modified z-transform)

    x[k+1] = a x[k] + (1 - a^(1-f)) u[k-D] + (a^(1-f) - a) u[k-D-1],   a = exp(-T/tau),

so with f = 0 it is the simulator's recursion (:class:`cd_core.fopdt.SampledFopdt` runs it). The
profile is y[k] = H x[k] + c + e[k]: H the m x q spatial responses of the q excitation signals, c a
constant per lane, e noise. For a trial (theta, tau) the best H and c are linear least squares, so
the fit minimises the profiled residual over (theta, tau) alone (variable projection): a grid over
whole samples D, a bounded search over tau for each, then a joint refinement of the fractional
theta and tau. The search runs on the data projected onto the span of the responses (m -> q
columns), which keeps every trial at O(N q^2); the span is found from a first pass and refreshed
once.

Standard errors come from the curvature of the profiled residual (numerical Hessian):
cov = 2 s^2 Hess^-1, s^2 the residual variance. Nothing here imports rclpy.
"""

from dataclasses import dataclass
import math
from typing import Tuple

from cd_core.fopdt import SampledFopdt
import numpy as np
from scipy import linalg, optimize

__all__ = ['DynamicsFit', 'fit_dynamics', 'fopdt_state', 'profiled_sse']

#: Relative tolerance of the time-constant searches.
_TAU_XTOL = 1e-4


@dataclass(frozen=True)
class DynamicsFit:
    """
    The identified dynamics.

    Attributes
    ----------
    theta_s, tau_s : float
        Dead time (any fraction of a sample) and time constant (s).
    theta_se_s, tau_se_s : float
        Their standard errors (s).
    sse : float
        Residual sum of squares of the projected data at the optimum.

    """

    theta_s: float
    tau_s: float
    theta_se_s: float
    tau_se_s: float
    sse: float


def fopdt_state(signals: np.ndarray, theta_s: float, tau_s: float,
                sample_time_s: float) -> np.ndarray:
    """
    Return x[k] of :class:`cd_core.fopdt.SampledFopdt` driven by ``signals`` (N, q), from rest.

    A trial dead time below 0 (a finite-difference step at theta = 0) counts as 0.
    """
    return SampledFopdt.from_continuous(max(theta_s, 0.0), tau_s, sample_time_s).response(
        signals)


def _centre(values: np.ndarray, difference: bool) -> np.ndarray:
    """Remove the per-lane constant (or, for drifting data, difference and remove the mean)."""
    if difference:
        values = np.diff(values, axis=0)
    return values - values.mean(axis=0)


def profiled_sse(projected: np.ndarray, total: float, signals: np.ndarray, theta_s: float,
                 tau_s: float, sample_time_s: float, difference: bool) -> float:
    """
    Return the residual sum of squares after the best H and constants, for one (theta, tau).

    ``projected`` are the centred profiles in the span of the responses (N x r) and ``total``
    their squared norm.
    """
    z = _centre(fopdt_state(signals, theta_s, tau_s, sample_time_s), difference)
    gram, cross = z.T @ z, z.T @ projected
    # ||P_Z Y||^2 = tr(Y^T Z (Z^T Z)^-1 Z^T Y): matrix products instead of a QR per trial.
    try:
        factor = linalg.cho_factor(gram)
        explained = float(np.sum(cross * linalg.cho_solve(factor, cross)))
    except linalg.LinAlgError:
        explained = float(np.sum(cross * (np.linalg.pinv(gram) @ cross)))
    return total - explained


def _best_tau(objective, tau_bounds: Tuple[float, float]) -> Tuple[float, float]:
    """Return (tau, sse) minimising ``objective(tau)`` on a log scale within the bounds."""
    lo, hi = math.log(tau_bounds[0]), math.log(tau_bounds[1])
    grid = np.linspace(lo, hi, 9)
    values = [objective(math.exp(g)) for g in grid]
    i = int(np.argmin(values))
    left, right = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    res = optimize.minimize_scalar(lambda g: objective(math.exp(g)), bounds=(left, right),
                                   method='bounded', options={'xatol': _TAU_XTOL})
    return (math.exp(res.x), float(res.fun)) if res.fun < values[i] else \
        (math.exp(grid[i]), float(values[i]))


def _span(profiles_c: np.ndarray, signals: np.ndarray, theta_s: float, tau_s: float,
          sample_time_s: float, difference: bool) -> np.ndarray:
    """Return an orthonormal basis (m x q) of the responses at a trial (theta, tau)."""
    z = _centre(fopdt_state(signals, theta_s, tau_s, sample_time_s), difference)
    h, *_ = np.linalg.lstsq(z, profiles_c, rcond=None)
    basis, _ = np.linalg.qr(h.T)
    return basis


def _search(projected, total, signals, t_s, difference, max_delay, tau_bounds):
    """Grid over whole-sample delays, tau by bounded search; return (D, tau, sse)."""
    best = (0, tau_bounds[0], math.inf)
    for delay in range(max_delay + 1):
        tau, sse = _best_tau(lambda tau: profiled_sse(projected, total, signals, delay * t_s,
                                                      tau, t_s, difference), tau_bounds)
        if sse < best[2]:
            best = (delay, tau, sse)
    return best


def fit_dynamics(profiles: np.ndarray, signals: np.ndarray, sample_time_s: float,
                 max_delay_samples: int, tau_bounds_s: Tuple[float, float],
                 difference: bool = False) -> DynamicsFit:
    """
    Fit theta and tau to profiles (N x m) driven by excitation signals (N x q).

    Parameters
    ----------
    profiles, signals : numpy.ndarray
        Measured profiles and input deviations (see :mod:`cd_identify.data`).
    sample_time_s : float
        T (s).
    max_delay_samples : int
        Largest dead time searched, in samples.
    tau_bounds_s : (float, float)
        Range of time constants searched (s).
    difference : bool
        Fit the first differences (for data with a drifting, random-walk disturbance).

    """
    t_s = sample_time_s
    profiles_c = _centre(profiles, difference)
    guess_tau = math.sqrt(tau_bounds_s[0] * tau_bounds_s[1])
    basis = _span(profiles_c, signals, 0.5 * max_delay_samples * t_s, guess_tau, t_s, difference)
    for _ in range(2):  # refresh the span once at the first estimate
        projected = profiles_c @ basis
        total = float(np.sum(projected ** 2))
        delay, tau, sse = _search(projected, total, signals, t_s, difference,
                                  max_delay_samples, tau_bounds_s)
        basis = _span(profiles_c, signals, delay * t_s, tau, t_s, difference)
    projected = profiles_c @ basis
    total = float(np.sum(projected ** 2))

    def objective(p: np.ndarray) -> float:
        return profiled_sse(projected, total, signals, p[0] * t_s, math.exp(p[1]), t_s,
                            difference)
    start = np.array([float(delay), math.log(tau)])
    low = [max(delay - 1.0, 0.0), math.log(tau_bounds_s[0])]
    high = [delay + 1.0, math.log(tau_bounds_s[1])]
    res = optimize.minimize(objective, start, method='Nelder-Mead',
                            bounds=list(zip(low, high)),
                            options={'xatol': 1e-4, 'fatol': 1e-12 * max(total, 1e-300)})
    p = res.x if res.fun <= objective(start) else start
    theta_s, tau_s = float(p[0] * t_s), float(math.exp(p[1]))
    se = _standard_errors(objective, p, profiles_c, basis, signals, t_s, difference)
    return DynamicsFit(theta_s=theta_s, tau_s=tau_s,
                       theta_se_s=se[0] * t_s, tau_se_s=se[1] * tau_s, sse=float(objective(p)))


def _standard_errors(objective, p, profiles_c, basis, signals, t_s, difference) -> np.ndarray:
    """Return the standard errors of (theta / T, log tau) from the profiled curvature."""
    z = _centre(fopdt_state(signals, p[0] * t_s, math.exp(p[1]), t_s), difference)
    h, *_ = np.linalg.lstsq(z, profiles_c, rcond=None)
    residual = profiles_c - z @ h
    dof = max(residual.size - h.size - profiles_c.shape[1] - 2, 1)
    variance = float(np.sum(residual ** 2)) / dof
    steps = np.array([1e-3, 1e-3])
    hess = np.zeros((2, 2))
    for i in range(2):
        for j in range(2):
            ei, ej = np.eye(2)[i] * steps[i], np.eye(2)[j] * steps[j]
            hess[i, j] = (objective(p + ei + ej) - objective(p + ei - ej)
                          - objective(p - ei + ej) + objective(p - ei - ej)) / (
                              4.0 * steps[i] * steps[j])
    try:
        cov = 2.0 * variance * np.linalg.inv(hess)
        return np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        return np.full(2, np.inf)
