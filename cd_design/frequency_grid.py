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

The peak over the grid is refined between the grid neighbours of the grid maximum on log omega,
for many curves at once (:func:`refined_peaks`: 17 points, then two parabola steps, one call per
stage for all curves), and flagged when the grid maximum is the first or last point: the worst
frequency may then lie outside the grid. For mu (:func:`mu_peaks`) the grid maximum is found
without iterating the D-scales where a cheap upper bound already rules a frequency out
(:func:`cd_design.mu.grid_maximum`), and the refinement starts its D-scales from the grid's.
Frequencies in rad/s, times in seconds.
"""

from dataclasses import dataclass
from typing import Callable, List, Optional, Tuple

from cd_design.mu import curve_start, grid_maximum, mu_upper_bound
import numpy as np

__all__ = ['Peak', 'mu_peaks', 'plant_frequency_grid', 'refine_mu_peaks', 'refined_peaks',
           'seed_scaled_grid']

#: Points of the first stage of the peak refinement (:func:`refined_peaks`).
_ZOOM_POINTS = 17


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


def _vertex(t: np.ndarray, f: np.ndarray, step: np.ndarray) -> np.ndarray:
    """Return the vertex of the parabola through (t, f) (K, 3) spaced by ``step``, clamped."""
    curvature = f[:, 0] - 2.0 * f[:, 1] + f[:, 2]
    concave = np.isfinite(curvature) & (curvature < 0)
    offset = np.divide(0.5 * (f[:, 0] - f[:, 2]), curvature, out=np.zeros_like(curvature),
                       where=concave)
    return np.asarray(t[:, 1] + step * np.clip(offset, -1.0, 1.0))


def refined_peaks(values: np.ndarray, omega_rad_s: np.ndarray,
                  at_omega: Callable[[np.ndarray], np.ndarray]) -> List[Peak]:
    """
    Return the peaks of K curves ``values`` (K, N) over ``omega_rad_s`` (N,), refined at once.

    ``at_omega`` maps frequencies (K, P) (rad/s, row k for curve k) to the curves' values there,
    (K, P). The refinement works on log omega, every curve in the same call: 17 points across
    the two grid intervals around the grid maximum (spacing h = 1/8 interval); then the vertex
    of the parabola through the best of them and its neighbours, with two points h/8 either
    side; then the vertex of those three. Each parabola step squares the distance to a smooth
    maximum (to about 1e-7 h here), so the value is exact to round-off; at a non-smooth peak the
    vertex steps are clamped to their brackets and the best point evaluated counts. A peak is
    the largest value evaluated, never below its grid maximum; entries of ``values`` known to be
    below their curve's maximum may be -inf.
    """
    values = np.atleast_2d(np.asarray(values, dtype=float))
    omega = np.asarray(omega_rad_s, dtype=float)
    rows = np.arange(values.shape[0])
    i = np.argmax(values, axis=1)
    at_end = (i == 0) | (i == omega.size - 1)
    best_value, best_omega = values[rows, i], omega[i]
    if omega.size > 1:
        lo = np.log(omega[np.maximum(i - 1, 0)])
        hi = np.log(omega[np.minimum(i + 1, omega.size - 1)])
        trial = np.linspace(lo, hi, _ZOOM_POINTS, axis=1)
        step = (hi - lo) / (_ZOOM_POINTS - 1)
        found = np.asarray(at_omega(np.exp(trial)), dtype=float)
        j = np.argmax(found, axis=1)
        stages = [(trial, found)]
        centre = np.clip(j, 1, _ZOOM_POINTS - 2)
        around = centre[:, None] + np.arange(-1, 2)[None, :]
        t = _vertex(trial[rows[:, None], around], found[rows[:, None], around], step)
        step = step / 8.0
        # Kept inside the bracket: at a grid end nothing outside the grid is evaluated.
        trial = np.clip(t[:, None] + step[:, None] * np.arange(-1.0, 2.0)[None, :],
                        lo[:, None], hi[:, None])
        found = np.asarray(at_omega(np.exp(trial)), dtype=float)
        stages.append((trial, found))
        trial = np.clip(_vertex(trial, found, step), lo, hi)[:, None]
        stages.append((trial, np.asarray(at_omega(np.exp(trial)), dtype=float)))
        for trial, found in stages:
            j = np.argmax(found, axis=1)
            better = found[rows, j] > best_value
            best_value = np.where(better, found[rows, j], best_value)
            best_omega = np.where(better, np.exp(trial[rows, j]), best_omega)
    return [Peak(float(v), float(w), bool(e)) for v, w, e in zip(best_value, best_omega, at_end)]


def mu_peaks(closed_loops: Callable[[np.ndarray], np.ndarray], omega_rad_s: np.ndarray,
             n_loops: int, log_d0: Optional[np.ndarray] = None
             ) -> Tuple[List[Peak], np.ndarray]:
    """
    Return the refined robust-performance mu peaks of ``n_loops`` loops and their grid log D.

    Parameters
    ----------
    closed_loops : callable
        Maps frequencies (K, P) rad/s (row k for loop k) to M (K, P, 3, 3).
    omega_rad_s : array_like
        The grid (N,), rad/s.
    n_loops : int
        K.
    log_d0 : array_like, optional
        Warm start log(d1, d2) on the grid, (K, N, 2) (a neighbouring lambda's); default
        :func:`cd_design.mu.curve_start`.

    Returns
    -------
    peaks : list of Peak
        Each loop's peak: the grid maximum of :func:`cd_design.mu.grid_maximum` (mu iterated
        only where it can be the maximum), refined by :func:`refined_peaks` with the D-scales
        started from the grid's, interpolated in log omega.
    log_d : numpy.ndarray
        log(d1, d2) on the grid (K, N, 2): optimal where mu was iterated, the start elsewhere.

    """
    omega = np.asarray(omega_rad_s, dtype=float)
    m = closed_loops(np.broadcast_to(omega, (int(n_loops), omega.size)))
    values, log_d = grid_maximum(m, curve_start(m) if log_d0 is None else log_d0)
    return refine_mu_peaks(closed_loops, omega, values, log_d), log_d


def refine_mu_peaks(closed_loops: Callable[[np.ndarray], np.ndarray], omega_rad_s: np.ndarray,
                    values: np.ndarray, log_d: np.ndarray) -> List[Peak]:
    """
    Return the refined mu peaks of K curves ``values`` (K, N) on ``omega_rad_s``.

    :func:`refined_peaks` with mu from :func:`cd_design.mu.mu_upper_bound`, its D-scales
    started from the grid's ``log_d`` (K, N, 2), interpolated in log omega.
    """
    omega = np.asarray(omega_rad_s, dtype=float)
    log_w = np.log(omega)

    def at(w: np.ndarray) -> np.ndarray:
        lw = np.log(w)
        start = np.stack([np.stack([np.interp(lw[k], log_w, log_d[k, :, c]) for c in (0, 1)],
                                   axis=-1) for k in range(lw.shape[0])])
        return mu_upper_bound(closed_loops(w), start).mu

    return refined_peaks(values, omega, at)
