"""
The frequency grid of the mu analyses, built from the plant, and the peak of a curve on it.

One builder serves the paper's continuous analysis (:mod:`cd_design.tuning`) and the sampled one
(:mod:`cd_design.sampled_tuning`), issue 11 item 7. The grid is log-spaced between

- low: ``decades_below`` decades under 1 / (theta + tau + T), the slowest dynamics of the loop,
  so the integral action's range is covered (the continuous grid of a design counts its T too:
  on a nearly static plant, theta + tau << T, lambda scales with T and the peak of w_P S lies
  near 1 / lambda);
- high: for the sampled loop ``nyquist_fraction`` of pi / T (it has nothing above); for the
  continuous one ``decades_above`` decades over 1 / min(theta, tau) (the larger of the two when
  one is zero), where mu of every IMC design has settled at its high-frequency level (about
  w_P(j inf) = 0.5 for the paper's weights).

So a time scaling t -> c t of theta, tau and T maps the grid to omega / c point by point: the mu
curves of a plant, its weights and lambda scaled together map exactly (mu is invariant under that
scaling), and no fixed band in rad/min decides what a slow or fast process gets.

The peak over the grid is refined between the grid neighbours of the grid maximum on log omega,
for many curves at once (:func:`refined_peaks`: 17 points, then the maximum of a quartic through
the best five, one call per stage for all curves), and flagged when the grid maximum is the
first or last point: the worst frequency may then lie outside the grid. For mu
(:func:`mu_peaks`) the grid maximum is found without iterating the D-scales where a cheap upper
bound already rules a frequency out (:func:`cd_design.mu.grid_maximum`), and the refinement
starts its D-scales from the grid's.
Frequencies in rad/s, times in seconds.
"""

from dataclasses import dataclass
from typing import Callable, List, Optional, Tuple

from cd_design.mu import curve_start, grid_maximum, mu_upper_bound
import numpy as np

__all__ = ['Peak', 'mu_peaks', 'plant_frequency_grid', 'refine_mu_peaks', 'refined_peaks',
           'refinement_points', 'seed_scaled_grid']

#: Points of the first stage of the peak refinement (:func:`refined_peaks`).
_ZOOM_POINTS = 17
_ZOOM_FRACTIONS = np.linspace(0.0, 1.0, _ZOOM_POINTS)


def plant_frequency_grid(theta_s: float, tau_s: float, sample_time_s: Optional[float] = None,
                         n_points: int = 400, decades_below: float = 3.0,
                         decades_above: float = 2.0,
                         nyquist_fraction: float = 0.9999,
                         low_period_s: float = 0.0) -> np.ndarray:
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
    low_period_s : float
        For the continuous grid (``sample_time_s`` None): a sample time (s) counted in the low
        end only, as the sampled grid counts T.

    """
    period = 0.0 if sample_time_s is None else float(sample_time_s)
    slow = float(theta_s) + float(tau_s) + (period if sample_time_s is not None
                                            else max(0.0, float(low_period_s)))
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


#: Maps five values at u = -2..2 to the coefficients a_0..a_4 of their quartic in u.
_QUARTIC = np.linalg.inv(np.vander(np.arange(-2.0, 3.0), 5, increasing=True))


def _quartic_vertex(f: np.ndarray) -> np.ndarray:
    """
    Return the maximum u in [-1, 1] of the quartic through f (K, 5) at u = -2..2 (0 if none).

    Newton's method on the quartic's derivative from u = 0, where the curve is concave.
    """
    a = f @ _QUARTIC.T
    u = np.zeros(f.shape[0])
    for _ in range(6):
        slope = a[:, 1] + u * (2.0 * a[:, 2] + u * (3.0 * a[:, 3] + u * 4.0 * a[:, 4]))
        curvature = 2.0 * a[:, 2] + u * (6.0 * a[:, 3] + u * 12.0 * a[:, 4])
        step = np.divide(slope, curvature, out=np.zeros_like(u), where=curvature < 0)
        u = np.clip(u - step, -1.0, 1.0)
    return np.where(np.isfinite(u), u, 0.0)


def refinement_points(omega: np.ndarray, i: np.ndarray) -> np.ndarray:
    """Return the first refinement points (K, 17), log omega, around grid indices i (K,)."""
    lo = np.log(omega[np.maximum(i - 1, 0)])
    hi = np.log(omega[np.minimum(i + 1, omega.size - 1)])
    return np.asarray(lo[:, None] + (hi - lo)[:, None] * _ZOOM_FRACTIONS)


def refined_peaks(values: np.ndarray, omega_rad_s: np.ndarray,
                  at_omega: Callable[[np.ndarray], np.ndarray],
                  first: Optional[Tuple[np.ndarray, np.ndarray]] = None) -> List[Peak]:
    """
    Return the peaks of K curves ``values`` (K, N) over ``omega_rad_s`` (N,), refined at once.

    ``at_omega`` maps frequencies (K, P) (rad/s, row k for curve k) to the curves' values there,
    (K, P). The refinement works on log omega, every curve in the same call: 17 points across
    the two grid intervals around the grid maximum (spacing h = 1/8 interval), then one point at
    the maximum of the quartic through the best of them and its four neighbours (within h of
    the best). At a smooth maximum that point is within about (h / peak width)^4 h of it, so
    its value is exact to round-off; at a non-smooth one the best point evaluated counts. A
    peak is the largest value evaluated, never below its grid maximum; entries of ``values``
    known to be below their curve's maximum may be -inf. ``first``: grid indices (K,) and the
    values (K, 17) at their first-stage points, computed ahead (used when the indices are the
    grid maxima).
    """
    values = np.atleast_2d(np.asarray(values, dtype=float))
    omega = np.asarray(omega_rad_s, dtype=float)
    rows = np.arange(values.shape[0])
    i = np.argmax(values, axis=1)
    at_end = (i == 0) | (i == omega.size - 1)
    best_value, best_omega = values[rows, i], omega[i]
    if omega.size > 1:
        trial = refinement_points(omega, i)
        lo, hi = trial[:, 0], trial[:, -1]
        step = (hi - lo) / (_ZOOM_POINTS - 1)
        if first is not None and np.array_equal(first[0], i):
            found = np.asarray(first[1], dtype=float)
        else:
            found = np.asarray(at_omega(np.exp(trial)), dtype=float)
        j = np.argmax(found, axis=1)
        centre = np.clip(j, 2, _ZOOM_POINTS - 3)
        around = centre[:, None] + np.arange(-2, 3)[None, :]
        u = _quartic_vertex(found[rows[:, None], around]) + (centre - j)
        # Within h of the best point and inside the bracket: nothing outside the grid.
        u = np.clip(u, -1.0, 1.0)
        vertex = np.clip(trial[rows, j] + step * u, lo, hi)[:, None]
        for trial, found in ((trial, found), (vertex, at_omega(np.exp(vertex)))):
            found = np.asarray(found, dtype=float)
            k = np.argmax(found, axis=1)
            better = found[rows, k] > best_value
            best_value = np.where(better, found[rows, k], best_value)
            best_omega = np.where(better, np.exp(trial[rows, k]), best_omega)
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
    start = curve_start(m) if log_d0 is None else np.asarray(log_d0, dtype=float)
    log_w = np.log(omega)
    ahead = []

    def first_stage(i: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        # The refinement's first points around the largest cap, iterated with the grid's.
        trial = refinement_points(omega, i)
        ahead.append(i)
        return closed_loops(np.exp(trial)), _interpolate(start, log_w, trial)

    values, log_d, first_mu = grid_maximum(m, start, first_stage)
    first = None if first_mu is None else (ahead[0], first_mu.reshape(len(ahead[0]), -1))
    return refine_mu_peaks(closed_loops, omega, values, log_d, first), log_d


def _interpolate(log_d: np.ndarray, log_w: np.ndarray, trial: np.ndarray) -> np.ndarray:
    """Return log D (K, N, 2) on the grid log_w interpolated at log omega ``trial`` (K, P)."""
    return np.stack([np.stack([np.interp(trial[k], log_w, log_d[k, :, c]) for c in (0, 1)],
                              axis=-1) for k in range(trial.shape[0])])


def refine_mu_peaks(closed_loops: Callable[[np.ndarray], np.ndarray], omega_rad_s: np.ndarray,
                    values: np.ndarray, log_d: np.ndarray,
                    first: Optional[Tuple[np.ndarray, np.ndarray]] = None) -> List[Peak]:
    """
    Return the refined mu peaks of K curves ``values`` (K, N) on ``omega_rad_s``.

    :func:`refined_peaks` (``first`` passed on) with mu from
    :func:`cd_design.mu.mu_upper_bound`, its D-scales started from the grid's ``log_d``
    (K, N, 2), interpolated in log omega.
    """
    omega = np.asarray(omega_rad_s, dtype=float)
    log_w = np.log(omega)

    def at(w: np.ndarray) -> np.ndarray:
        return mu_upper_bound(closed_loops(w), _interpolate(log_d, log_w, np.log(w))).mu

    return refined_peaks(values, omega, at, first)
