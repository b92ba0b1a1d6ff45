"""
The frequency grid of the mu analyses, built from the plant, and the peak of a curve on it.

One builder serves the paper's continuous analysis (:mod:`cd_design.tuning`) and the sampled one
(:mod:`cd_design.sampled_tuning`), issue 11 item 7. The grid is log-spaced between

- low: ``decades_below`` decades under 1 / (theta + tau + T), the slowest dynamics of the loop
  (T = 0 for the continuous loop), so the integral action's range is covered;
- high: for the sampled loop ``nyquist_fraction`` of pi / T (it has nothing above); for the
  continuous one ``decades_above`` decades over 1 / min(theta, tau) (the larger of the two when
  one is zero), where mu of every IMC design has settled at its high-frequency level (about
  w_P(j inf) = 0.5 for the paper's weights).

So a time scaling t -> c t of theta, tau and T maps the grid to omega / c point by point: the mu
curves of a plant, its weights and lambda scaled together map exactly (mu is invariant under that
scaling), and no fixed band in rad/min decides what a slow or fast process gets.

The peak over the grid is refined between the grid neighbours of the grid maximum by a
vectorized zoom on log omega (:func:`refined_peak`: six stages of 17 points, each shrinking the
bracket 8-fold, so one call per stage instead of one per golden-section step), and flagged when
the grid maximum is the first or last point: the worst frequency may then lie outside the grid.
Frequencies in rad/s, times in seconds.
"""

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

__all__ = ['Peak', 'plant_frequency_grid', 'refined_peak', 'seed_scaled_grid']

#: Stages and points per stage of the peak refinement (:func:`refined_peak`).
_ZOOM_STAGES, _ZOOM_POINTS = 6, 17


def plant_frequency_grid(theta_s: float, tau_s: float, sample_time_s: Optional[float] = None,
                         n_points: int = 400, decades_below: float = 3.0,
                         decades_above: float = 2.0,
                         nyquist_fraction: float = 0.9999) -> np.ndarray:
    """
    Return a log grid (rad/s) that follows the plant (module docstring).

    Parameters
    ----------
    theta_s, tau_s : float
        Dead time and time constant of p(s), eq. (28), seconds.
    sample_time_s : float, optional
        T in seconds: the grid of the sampled loop, up to ``nyquist_fraction`` pi / T. None:
        the continuous loop's, up to ``decades_above`` decades over 1 / min(theta, tau).
    n_points : int
        Number of frequencies (>= 2).
    decades_below, decades_above : float
        Decades under 1 / (theta + tau + T) and over 1 / min(theta, tau).
    nyquist_fraction : float
        Top of the sampled grid as a fraction of the Nyquist frequency, in (0, 1].

    """
    period = 0.0 if sample_time_s is None else float(sample_time_s)
    slow = float(theta_s) + float(tau_s) + period
    if not (np.isfinite(slow) and slow > 0 and theta_s >= 0 and tau_s >= 0 and period >= 0):
        raise ValueError(f'need theta >= 0, tau >= 0, T >= 0 s and theta + tau + T > 0, got '
                         f'{theta_s}, {tau_s}, {sample_time_s}')
    low = 10.0 ** (-float(decades_below)) / slow
    if sample_time_s is None:
        positive = [t for t in (float(theta_s), float(tau_s)) if t > 0]
        high = 10.0 ** float(decades_above) / min(positive)
    else:
        if not (period > 0 and 0 < nyquist_fraction <= 1):
            raise ValueError(f'need T > 0 and 0 < nyquist_fraction <= 1, got {sample_time_s}, '
                             f'{nyquist_fraction}')
        high = nyquist_fraction * np.pi / period
    if int(n_points) < 2 or not 0 < low < high:
        raise ValueError(f'bad grid: n_points {n_points}, {low} .. {high} rad/s')
    return np.logspace(np.log10(low), np.log10(high), int(n_points))


#: The seed's grid for the full-order designs, 1e-4..1e2 rad/min on the paper machine (theta
#: 120 s, tau 31.98 s; its sampled form ends at 0.999 pi / T with T = 20 s), written as decades
#: around the plant's time scales so that it follows theta, tau and T like the IMC grid.
_SEED_LOW_RAD_S, _SEED_HIGH_RAD_S = 1e-4 / 60.0, 1e2 / 60.0
_SEED_THETA_S, _SEED_TAU_S, _SEED_T_S = 120.0, 31.98, 20.0


def seed_scaled_grid(theta_s: float, tau_s: float, sample_time_s: Optional[float] = None,
                     n_points: int = 400) -> np.ndarray:
    """
    Return the full-order designs' grid (rad/s): the seed's, scaled to the plant.

    The DK-iteration (:mod:`cd_design.dk`) and the full-block design fit D-scales over the grid,
    and their fits and figures (seed section 5.2: mu 0.96) were checked on the seed's 1e-4..1e2
    rad/min. This grid is exactly that on the paper machine and maps to omega / c under a time
    scaling t -> c t of theta, tau and T, as :func:`plant_frequency_grid` does (which it calls
    with the decades that give the seed's ends).
    """
    period = None if sample_time_s is None else float(sample_time_s)
    seed_slow = _SEED_THETA_S + _SEED_TAU_S + (0.0 if period is None else _SEED_T_S)
    below = float(np.log10(1.0 / (seed_slow * _SEED_LOW_RAD_S)))
    above = float(np.log10(_SEED_HIGH_RAD_S * min(_SEED_THETA_S, _SEED_TAU_S)))
    return plant_frequency_grid(theta_s, tau_s, period, n_points=n_points, decades_below=below,
                                decades_above=above, nyquist_fraction=0.999)


@dataclass(frozen=True)
class Peak:
    """
    The peak over frequency of a mu curve.

    Attributes
    ----------
    value : float
        The refined peak (at least the grid maximum).
    omega_rad_s : float
        Where it is, rad/s.
    at_grid_end : bool
        True when the grid maximum is the first or last grid point.

    """

    value: float
    omega_rad_s: float
    at_grid_end: bool


def refined_peak(values: np.ndarray, omega_rad_s: np.ndarray,
                 at_omega: Callable[[np.ndarray], np.ndarray]) -> Peak:
    """
    Return the peak of ``values`` over ``omega_rad_s``, refined between its grid neighbours.

    ``at_omega`` evaluates the curve at an array of frequencies (rad/s), vectorized. The
    refinement zooms in on log omega: 17 points across the two grid intervals around the grid
    maximum, then 17 across the two intervals around the best of those, six times (each stage
    shrinks the bracket 8-fold: to 4e-6 of a grid interval, so the peak value is exact to the
    curve's curvature times that squared). The result is never below the grid maximum.
    """
    values = np.asarray(values, dtype=float)
    omega = np.asarray(omega_rad_s, dtype=float)
    i = int(np.argmax(values))
    at_end = i in (0, omega.size - 1)
    lo, hi = np.log(omega[max(i - 1, 0)]), np.log(omega[min(i + 1, omega.size - 1)])
    best_value, best_omega = float(values[i]), float(omega[i])
    for _ in range(_ZOOM_STAGES if hi > lo else 0):
        trial = np.linspace(lo, hi, _ZOOM_POINTS)
        found = np.asarray(at_omega(np.exp(trial)), dtype=float)
        j = int(np.argmax(found))
        if found[j] > best_value:
            best_value, best_omega = float(found[j]), float(np.exp(trial[j]))
        lo, hi = trial[max(j - 1, 0)], trial[min(j + 1, _ZOOM_POINTS - 1)]
    return Peak(best_value, best_omega, bool(at_end))
