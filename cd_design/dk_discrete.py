"""
From the DK controller to the one that runs, seed section 5.2: grids, reduction, discretization.

:func:`dk_frequency_grid` is the grid of the DK-iteration (the seed's, scaled to the plant) and
:func:`design_grid` the s of the design model on it (j omega, or the w-plane j nu for
``sampled``). :func:`reduce_controller` is the balanced truncation (slycot ab09ad) and
:func:`choose_reduction` the smallest order whose design mu is within a tolerance of the full
order's (``DkResult.reduced``). :func:`discretize_controller` is the discrete K at the sample time
T (pre-warped at :func:`crossover_frequency` for ``tustin``) and :func:`conditioned_discrete` its
minimal balanced realization (:mod:`cd_design.realization`), flagged when the response moved.
:func:`discrete_mode_loop` (closed-loop poles in z) and :func:`discrete_mu` (mu of the sampled
loop's M, the same mu as eq. 50 for T -> 0) check a discrete controller in the loop that runs:
the exact sampled plant sigma_i z^-N ZOH{1/(tau s + 1)} of :mod:`cd_design.sampled`, N = theta / T
(the exact delay). Used by
:mod:`cd_design.dk` (the iteration) and :mod:`cd_design.full_block` (the ``hinf`` mode bank).

Discretization of the ``pade`` controller: ``zoh`` by default. The H-inf controller can have fast
poles (up to ~1e6 rad/s at the optimum, a few rad/s at 1.001 gamma_opt, against pi/T = 0.16
rad/s): ZOH maps them to z = exp(-T |p|) ~ 0, harmless, where Tustin puts them next to z = -1
(lightly damped alternation) and pre-warping only fixes one frequency. On the paper's problem the
sampled-loop mu was 1.33 (ZOH) against 2.84 (Tustin pre-warped at crossover); both are above 1
because of the Pade, not of the discretization, hence ``sampled``. Times in seconds, s in rad/s.
"""

from typing import Callable, List, Optional, Tuple
import warnings

from cd_core.lti import Lti
from cd_core.weights import Weights
from cd_design.frequency_grid import seed_scaled_grid
from cd_design.method_names import DESIGN_MODELS
from cd_design.mu import mu_upper_bound
from cd_design.norms import closed_loop_stable
from cd_design.realization import conditioned_realization, ConditionedRealization
from cd_design.realization import REALIZATION_TOLERANCE
from cd_design.sampled import closed_loop_poles, sampled_closed_loop, SampledPlant
import control as ct
import numpy as np
from scipy import signal

__all__ = ['choose_reduction', 'conditioned_discrete', 'crossover_frequency', 'design_grid',
           'discrete_mode_loop', 'discrete_mu', 'discretize_controller', 'dk_frequency_grid',
           'reduce_controller']


def dk_frequency_grid(design_model: str, n_frequencies: int, sample_time_s: float,
                      theta_s: float, tau_s: float) -> np.ndarray:
    """
    Return the DK grid (rad/s): the seed's, scaled to the plant (``seed_scaled_grid``).

    ``pade``: 1e-4..1e2 rad/min on the paper machine; ``sampled``: 1e-4 rad/min to 0.999 of
    the Nyquist frequency pi / T. Both follow theta, tau and T.
    """
    period = sample_time_s if design_model == 'sampled' else None
    return seed_scaled_grid(theta_s, tau_s, period, n_points=n_frequencies)


def design_grid(omega_rad_s: np.ndarray, design_model: str,
                sample_time_s: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (omega, s) of the design model's mu curve: s = j omega, or j nu for ``sampled``.

    ``sampled`` keeps omega below 0.999 of the Nyquist frequency and maps it to the w-plane
    frequency nu = (2/T) tan(omega T / 2).
    """
    omega = np.asarray(omega_rad_s, dtype=float)
    if design_model == 'pade':
        return omega, 1j * omega
    if design_model != 'sampled':
        raise ValueError(f"design_model '{design_model}' is unknown (use {DESIGN_MODELS})")
    omega = omega[omega <= 0.999 * np.pi / sample_time_s]
    return omega, 2j / sample_time_s * np.tan(omega * sample_time_s / 2.0)


def reduce_controller(k: Lti, order: int) -> Lti:
    """Return the balanced truncation of a continuous K to ``order`` states (slycot ab09ad)."""
    sys = ct.balred(ct.ss(*k.require_continuous('a controller to reduce')), int(order),
                    method='truncate')
    return Lti(sys.A, sys.B, sys.C, sys.D)


def discretize_controller(k: Lti, sample_time_s: float, method: str = 'zoh',
                          prewarp_rad_s: Optional[float] = None) -> Lti:
    """Return the discrete K (dt = T) of a continuous K: ``zoh`` (step invariant) or ``tustin``."""
    k.require_continuous('a controller to discretize')
    if method == 'zoh':
        ad, bd, cd, dd, _ = signal.cont2discrete(tuple(k), sample_time_s, method='zoh')
    elif method == 'tustin':
        sys = ct.c2d(ct.ss(*k), sample_time_s, method='tustin', prewarp_frequency=prewarp_rad_s)
        ad, bd, cd, dd = sys.A, sys.B, sys.C, sys.D
    else:
        raise ValueError(f"discretization '{method}' is unknown (use zoh or tustin)")
    return Lti(ad, bd, cd, dd, dt=float(sample_time_s))


def discrete_mode_loop(kd: Lti, sigma: float, theta_s: float, tau_s: float,
                       sample_time_s: float) -> np.ndarray:
    """
    Return the closed-loop poles (z) of one mode: discrete K with the exact sampled plant.

    Mode i's plant is sigma_i z^-N ZOH{1/(tau s + 1)}; the poles of (sigma p, k) are those of
    (p, sigma k), which :func:`cd_design.sampled.closed_loop_poles` assembles. ``kd`` must be a
    discrete :class:`Lti` at ``sample_time_s`` (a continuous one is refused).
    """
    kd.require_discrete(sample_time_s, 'the mode controller')
    scaled = Lti(kd.a, kd.b, sigma * kd.c, sigma * kd.d, kd.dt)
    return closed_loop_poles(SampledPlant(theta_s, tau_s, sample_time_s), scaled)


def discrete_mu(kd: Lti, theta_s: float, tau_s: float, weights: Weights, sample_time_s: float,
                omega_rad_s: np.ndarray, sigma: float = 1.0) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (omega, mu) of the sampled loop below the Nyquist frequency (exact delay).

    The sampled-loop M of :mod:`cd_design.sampled` (the weighted plants discretized whole);
    mu does not depend on sigma (k_i = k / sigma_i), so ``kd`` / sigma is analysed at sigma = 1.
    ``kd`` must be a discrete :class:`Lti` at ``sample_time_s``.
    """
    kd.require_discrete(sample_time_s, 'the controller of the sampled loop')
    omega = np.asarray(omega_rad_s, float)
    omega = omega[omega < np.pi / sample_time_s]
    m = sampled_closed_loop(SampledPlant(theta_s, tau_s, sample_time_s), kd, weights, omega)
    return omega, mu_upper_bound(m).mu


def crossover_frequency(k: Lti, tau_s: float, omega: np.ndarray) -> float:
    """Return the first frequency (rad/s) where |L| = |p k| falls below 1 (Tustin's pre-warp)."""
    s = 1j * omega
    loop = np.abs(k.at(s)[:, 0, 0] / (tau_s * s + 1.0))
    below = np.flatnonzero(loop < 1.0)
    return float(omega[below[0]]) if below.size else float(omega[-1])


def conditioned_discrete(k: Lti, period: float, method: str, prewarp: Optional[float],
                         flags: List[str], what: str) -> ConditionedRealization:
    """
    Return the discretized K in a minimal balanced realization; flag a changed response.

    A response changed by more than :data:`cd_design.realization.REALIZATION_TOLERANCE`
    (relative) appends a flag for ``what`` to ``flags`` and warns (RuntimeWarning).
    """
    result = conditioned_realization(discretize_controller(k, period, method, prewarp))
    if result.response_change > REALIZATION_TOLERANCE:
        flag = (f'{what}: the conditioned realization changes the frequency response by '
                f'{result.response_change:.3g} (relative), more than {REALIZATION_TOLERANCE:g}')
        warnings.warn(f'dk_full_order: {flag}', RuntimeWarning, stacklevel=3)
        flags.append(flag)
    return result


def choose_reduction(k: Lti, g: ct.StateSpace, design_peak: Callable[[Lti], float],
                     order: Optional[int], tolerance: float, full_peak: float,
                     flags: List[str]) -> Tuple[Lti, float]:
    """
    Return (reduced K, its design peak mu): the smallest order within the tolerance.

    ``design_peak`` is the peak mu of a controller on the design model ``g``. A given ``order``
    whose loop is unstable is a ValueError; when no order 1..n-1 has a stable loop within
    ``tolerance`` (relative) of ``full_peak``, K itself, flagged in ``flags`` and warned about.
    """
    n = k.order
    if order is not None:
        red = reduce_controller(k, int(order))
        if not closed_loop_stable(g, red):
            raise ValueError(f'dk_full_order: the requested reduced order {int(order)} (of '
                             f'{n}) gives an unstable closed loop on the design model')
        return red, design_peak(red)
    for q in range(1, n):
        red = reduce_controller(k, q)
        if closed_loop_stable(g, red):
            peak = design_peak(red)
            if peak <= full_peak * (1.0 + tolerance):
                return red, peak
    flag = (f'reduced: no balanced truncation of order 1..{n - 1} has a stable loop with a '
            f'design mu within {tolerance:g} of that of the full order; the reduced controller is '
            f'the full order {n}')
    warnings.warn(f'dk_full_order: {flag}', RuntimeWarning, stacklevel=3)
    flags.append(flag)
    return k, float(full_peak)
