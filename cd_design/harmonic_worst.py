"""
The lower bound beside the exact sampled-data bound: a worst perturbation, built and checked.

At the peak frequency omega of the robust-stability bound (:mod:`cd_design.harmonic`) the
support points give the perturbation values the loop needs at the aliases omega + j 2 pi / T,
|j| <= 1 (the aliases that matter most: those beyond are left near zero). A stable, real-rational
Delta of H-infinity norm ``gain`` < 1 takes those phases there::

    Delta(s) = gain L(s) B(s),

L an 8th-order Butterworth low-pass between the first and second aliases (|L| <= 1: it leaves
the aliases beyond |j| = 1 near zero), B an all-pass (|B| = 1): a sign and a first-order section
(a - s) / (a + s) for the base frequency, one second-order section
(s^2 - 2 zeta w s + w^2) / (s^2 + 2 zeta w s + w^2) per alias, each solved in closed form for
its frequency's phase in turn until all agree (the narrow sections barely touch the other
frequencies). :func:`perturbed_radius` is the exact closed-loop pole magnitude of the sampled
loop with that Delta (the perturbed continuous plant discretized in one piece by its zero-order
hold): above 1 the perturbation destabilizes the loop. Times in seconds, frequencies in rad/s.
"""

from typing import Dict, List, Sequence, Tuple

from cd_core.lti import Lti
from cd_core.weights import Weights
from cd_design.harmonic import harmonic_peaks, harmonic_terms, worst_deltas
from cd_design.sampled import loop_matrix, SampledPlant, series
import numpy as np
from scipy.linalg import expm

__all__ = ['matched_all_pass', 'perturbed_radius', 'worst_perturbation']

#: A rational function (num, den) of s, highest power first.
Rational = Tuple[np.ndarray, np.ndarray]


def _wrap(phase: np.ndarray, top: float) -> np.ndarray:
    """Return phase + 2 pi k in (top - 2 pi, top]."""
    return np.asarray(top - np.mod(top - phase, 2.0 * np.pi))


def matched_all_pass(frequencies_rad_s: Sequence[float], phases_rad: Sequence[float],
                     zeta: float = 0.01, sweeps: int = 40) -> Rational:
    """
    Return an all-pass B(s) with phase ``phases_rad[i]`` (mod 2 pi) at ``frequencies_rad_s[i]``.

    A sign and a first-order section for the first frequency, a second-order section of damping
    ``zeta`` for each other (module docstring). Raises ValueError when the sweeps leave a phase
    off by more than 1e-9 rad.
    """
    omega = np.asarray(frequencies_rad_s, dtype=float)
    target = np.asarray(phases_rad, dtype=float)
    sign, a, w_n = 1.0, 1e9 * omega[0], omega[1:].copy()

    def sections(w: np.ndarray, at: np.ndarray) -> np.ndarray:
        return np.asarray(-2.0 * np.arctan2(2 * zeta * w[:, None] * at, w[:, None] ** 2 - at ** 2))

    def phase(at: np.ndarray) -> np.ndarray:
        return np.asarray(np.angle(sign) - 2.0 * np.arctan(at / a)
                          + sections(w_n, at).sum(axis=0))

    for _ in range(sweeps):
        need = float(_wrap(target[0] - sections(w_n, omega[:1]).sum(), 0.0))
        sign = 1.0 if need > -np.pi else -1.0
        need = need if sign > 0 else need + np.pi
        a = omega[0] / np.tan(-need / 2.0) if need < -1e-15 else 1e9 * omega[0]
        for i in range(w_n.size):
            at = omega[i + 1:i + 2]
            others = phase(at)[0] - sections(w_n[i:i + 1], at)[0, 0]
            beta = -float(_wrap(target[i + 1] - others, 0.0)) / 2.0
            beta = min(max(beta, 1e-12), np.pi - 1e-12)
            half = zeta * omega[i + 1] / np.tan(beta)
            w_n[i] = half + np.sqrt(half * half + omega[i + 1] ** 2)
    miss = np.abs(_wrap(phase(omega) - target, np.pi))
    if np.max(miss) > 1e-9:
        raise ValueError(f'the all-pass phases did not converge (miss {np.max(miss):.3g} rad)')
    num, den = np.array([-sign, sign * a]), np.array([1.0, a])
    for w in w_n:
        num = np.polymul(num, [1.0, -2 * zeta * w, w * w])
        den = np.polymul(den, [1.0, 2 * zeta * w, w * w])
    return num, den


def worst_perturbation(plant: SampledPlant, controller: Lti, weights: Weights,
                       omega_rad_s: np.ndarray, gain: float = 0.9999
                       ) -> Tuple[Dict[str, Dict[str, List[float]]], float]:
    """
    Return Delta_I and Delta_O ({num, den} each) of norm ``gain`` and the bound's 1 / mu there.

    Built at the peak over ``omega_rad_s`` of the robust-stability bound of the loop, from the
    aliases |j| <= 1 alone (1 / mu: the scale at which those values reach the target).
    """
    from scipy import signal  # design and test time only
    peak = harmonic_peaks(plant, [controller], weights, omega_rad_s, False)[0]
    base = np.array([[peak.omega_rad_s]])
    terms = harmonic_terms(plant, [controller], weights, base, False, aliases=1)
    terms = type(terms)(**{**terms.__dict__, 'tail': np.zeros_like(terms.tail)})
    r, delta_i, delta_o = worst_deltas(terms, weights, base)
    period = plant.sample_time_s
    alias = peak.omega_rad_s + np.arange(-1, 2) * 2.0 * np.pi / period
    frequency = np.abs(alias)
    cutoff = np.sqrt((2.0 * np.pi / period + peak.omega_rad_s)
                     * (4.0 * np.pi / period - peak.omega_rad_s))
    low_num, low_den = signal.butter(8, cutoff, analog=True)
    low = np.polyval(low_num, 1j * frequency) / np.polyval(low_den, 1j * frequency)
    out: Dict[str, Dict[str, List[float]]] = {}
    for key, values in (('input', delta_i[0, 0]), ('output', delta_o[0, 0])):
        wanted = np.where(alias > 0, values, np.conj(values))
        num, den = matched_all_pass(frequency[[1, 0, 2]],
                                    np.angle(wanted / low)[[1, 0, 2]])
        out[key] = {'num': list(gain * np.polymul(num, low_num)),
                    'den': list(np.polymul(den, low_den))}
    return out, float(r[0, 0])


def _ss(num: np.ndarray, den: np.ndarray) -> Lti:
    """Return a continuous realization of num(s)/den(s)."""
    from scipy import signal
    a, b, c, d = signal.tf2ss(num, den)
    return Lti(np.atleast_2d(a), np.reshape(b, (-1, 1)), np.reshape(c, (1, -1)),
               np.atleast_2d(d))


def perturbed_radius(plant: SampledPlant, controller: Lti, weights: Weights,
                     deltas: Dict[str, Dict[str, Sequence[float]]]) -> float:
    """
    Return max |pole| of the sampled loop on the plant (1 + w_O Delta_O) p (1 + w_I Delta_I).

    The continuous rational part (lag and both factors) is held and sampled in one piece (the
    matrix exponential of its realization), the dead time is the delay line of the loop.
    """
    system = _ss(np.array([1.0]), np.array([plant.tau_s, 1.0]))
    for key, weight in (('input', weights.w_i), ('output', weights.w_o)):
        w_num, w_den = (np.asarray(p, dtype=float) for p in weight.num_den())
        d_num = np.asarray(deltas[key]['num'], dtype=float)
        d_den = np.asarray(deltas[key]['den'], dtype=float)
        den = np.polymul(w_den, d_den)
        num = np.polyadd(den, np.polymul(w_num, d_num))
        system = series(system, _ss(num, den))
    a, b, c, _ = system
    n = a.shape[0]
    block = np.zeros((n + 1, n + 1))
    block[:n, :n], block[:n, n:] = a, b
    phi = expm(block * plant.sample_time_s)
    lag = Lti(phi[:n, :n], phi[:n, n:], c, np.zeros((1, 1)), plant.sample_time_s)
    closed = loop_matrix(lag, plant.delay_samples, controller)
    return float(np.max(np.abs(np.linalg.eigvals(closed))))
