"""
The loop that runs: per-mode analysis of the sampled SVD loop.

The node runs each mode controller as a discrete system k(z) at the sample time T, the actuators
hold each setpoint for one sample (zero-order hold) and the profile is sampled (through the
scanner's MD/CD estimator F(z), if any). So the loop whose stability and robustness matter is
the discrete one::

    L(z) = k(z) F(z) P(z),  P(z) = z^-N ZOH{exp(-f T s) / (tau s + 1)},  theta = (N + f) T,

with 0 <= f < 1 (the modified z-transform: a fractional dead time adds one state holding the
previous input, :func:`zoh`), and F(z) = alpha z / (z - (1 - alpha)) the exponential filter of
:class:`cd_core.mdcd.ExponentialFilter` (alpha = 1: no estimator, F = 1). The estimator acts on
the measurement, so every formula below holds with k F in place of k (:meth:`SampledPlant.in_loop`)
while the uncertainty and the performance stay on the physical output. sigma_i cancels against
k_i = k / sigma_i, eq. 25, as in Corollary 8. Nominal stability is read from the eigenvalues of
the closed-loop state matrix (plant lag, N delay states, estimator and controller states).

How the continuous uncertainty weights enter. The true plant of one mode is
(1 + w_O Delta_O) p (1 + w_I Delta_I) acting on the held actuator signal, sampled at the scanner.
For any constant complex Delta_I, Delta_O the sampled plant is exactly::

    ZOH{(1 + w_O D_O) p (1 + w_I D_I)} = ZOH{p} + D_I ZOH{w_I p} + D_O ZOH{w_O p}
                                         + D_O D_I ZOH{w_O w_I p},

since the zero-order-hold equivalent is linear and a constant factor passes through it. That is
an LFT in diag(D_I, D_O) with the weighted plants discretized in one piece (inputs of Delta_I:
the held setpoint u; of Delta_O: the sampled weighted output), so the mu test of each frequency
is exact for every Delta that is constant over the band where p's aliases matter; p is a low-pass
lag, so the aliases at omega + k 2 pi / T are weak below Nyquist and frequency-dependent Delta of
H-infinity norm <= 1 are covered to that accuracy (the time-domain falsification tests check it).
The continuous-time shortcut of putting w(j omega) beside a held-and-sampled P(z) is not exact:
it ignores that the weight acts before the sampler. Performance is a specification on the sampled
error sequence, so w_P(j omega) weights the sampled sensitivity at the same omega.

With z_I = u, z_O the sampled w_O-weighted output and z_P = w_P (y - r) the closed loop seen by
diag(Delta_I, Delta_O, Delta_P) is, with S = 1 / (1 + P k) and Q_x = z^-N ZOH{w_x p}::

    M = [[ -k S Q_I,               -k S,       k S    ],
         [ Q_IO - Q_O k S Q_I,     -Q_O k S,   Q_O k S],
         [ w_P S Q_I,               w_P S,    -w_P S  ]]

which for T -> 0 is diag(1/w_I, 1, 1) M_cont diag(w_I, 1, 1): the same mu as the paper's M_i.
Frequencies run up to the Nyquist frequency pi / T (the grid of
:func:`cd_design.frequency_grid.plant_frequency_grid`, shared with the continuous analysis).
Times in seconds, frequencies in rad/s.
"""

from dataclasses import dataclass
from functools import lru_cache
from typing import Dict, List, Optional, Sequence, Tuple

from cd_core.fopdt import SampledFopdt
from cd_core.lti import Lti, responses
from cd_core.weights import Weights
import numpy as np
from numpy.typing import ArrayLike

__all__ = ['SampledPlant', 'closed_loop_matrix', 'closed_loop_poles', 'controller_responses',
           'loop_matrix', 'sampled_closed_loop', 'sampled_closed_loops', 'series', 'siso_response',
           'spectral_radii', 'spectral_radius', 'zoh']

#: Largest N = theta / T handled (a state per sample of dead time).
MAX_DELAY_SAMPLES = 10_000


def zoh(num: ArrayLike, den: ArrayLike, sample_time_s: float, fraction: float = 0.0) -> Lti:
    """
    Return the zero-order-hold equivalent of exp(-f T s) num(s)/den(s), s in rad/s, 0 <= f < 1.

    Exact: the matrix exponential of [[A, B], [0, 0]] t of a controllable canonical realization.
    A proper (not strictly proper) num/den keeps its feedthrough. With f > 0 (the modified
    z-transform) the input of the last sample is one more state: over a sample the system sees
    u[k-1] for f T, then u[k], so x[k+1] = Phi x[k] + G0 u[k] + G1 u[k-1] with
    G0 = int_0^{(1-f) T} e^{A s} ds B and G1 = e^{A (1-f) T} int_0^{f T} e^{A s} ds B.
    """
    numerator = np.trim_zeros(np.atleast_1d(np.asarray(num, dtype=float)), 'f')
    denominator = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=float)), 'f')
    if denominator.size == 0 or numerator.size > denominator.size:
        raise ValueError('zoh needs a proper transfer function (deg num <= deg den)')
    numerator, denominator = numerator / denominator[0], denominator / denominator[0]
    n = denominator.size - 1
    numerator = np.concatenate([np.zeros(n + 1 - numerator.size), numerator])
    d = float(numerator[0])
    if n == 0:
        return Lti(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[d]]),
                   float(sample_time_s))
    a = np.zeros((n, n))
    a[0, :] = -denominator[1:]
    a[1:, :-1] = np.eye(n - 1)
    b = np.zeros(n)
    b[0] = 1.0
    c = numerator[1:] - d * denominator[1:]
    from scipy.linalg import expm  # design time only: the node's start stays without scipy
    block = np.zeros((n + 1, n + 1))
    block[:n, :n], block[:n, n] = a, b
    period = float(sample_time_s)
    if fraction <= 0.0:
        phi = expm(block * period)
        return Lti(phi[:n, :n], phi[:n, n:].copy(), c[None, :], np.array([[d]]), period)
    late, early = expm(block * (1.0 - fraction) * period), expm(block * fraction * period)
    g1 = late[:n, :n] @ early[:n, n]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n] = late[:n, :n] @ early[:n, :n], g1
    b_big = np.concatenate([late[:n, n], [1.0]])[:, None]
    # At t = kT the delayed input is still u[k-1]: the feedthrough reads the extra state.
    return Lti(big, b_big, np.concatenate([c, [d]])[None, :], np.zeros((1, 1)), period)


def siso_response(system: Lti, omega_rad_s: np.ndarray) -> np.ndarray:
    """Return a SISO system's frequency response at omega (rad/s), shape of omega."""
    omega = np.asarray(omega_rad_s, dtype=float)
    return system.response(omega.ravel())[:, 0, 0].reshape(omega.shape)


def controller_responses(controllers: Sequence[Lti], omega_rad_s: np.ndarray) -> np.ndarray:
    """Return K SISO discrete controllers' responses, row k at its own omega (K, P) rad/s."""
    omega = np.asarray(omega_rad_s, dtype=float).reshape(len(controllers), -1)
    out = np.empty(omega.shape, dtype=complex)
    orders = np.array([c.order for c in controllers])
    for order in np.unique(orders):  # one batched evaluation per controller order
        rows = [int(r) for r in np.flatnonzero(orders == order)]
        z = np.exp(1j * omega[rows] * np.array([controllers[r].dt for r in rows])[:, None])
        realizations = [(c.a, c.b, c.c, c.d) for c in (controllers[r] for r in rows)]
        out[rows] = responses(realizations, z)[:, :, 0, 0]
    return out


def _polymul(*factors: Tuple[ArrayLike, ArrayLike]) -> Tuple[np.ndarray, np.ndarray]:
    num, den = np.array([1.0]), np.array([1.0])
    for f_num, f_den in factors:
        num = np.polymul(num, np.asarray(f_num, dtype=float))
        den = np.polymul(den, np.asarray(f_den, dtype=float))
    return num, den


@dataclass(frozen=True)
class SampledPlant:
    """
    One mode's plant as the sampled loop sees it: z^-N ZOH{exp(-theta s) / (tau s + 1)}.

    Attributes
    ----------
    theta_s, tau_s : float
        Dead time and time constant of p(s), eq. (28), seconds; theta need not be a whole
        number of samples (the modified z-transform).
    sample_time_s : float
        T in seconds.
    estimator_alpha : float
        Weight of the newest scan in the scanner's MD/CD filter, 0 < alpha <= 1 (1: the whole
        profile is measured, no estimator in the loop).

    """

    theta_s: float
    tau_s: float
    sample_time_s: float
    estimator_alpha: float = 1.0

    def __post_init__(self) -> None:
        """Refuse a dead time, time constant, sample time or estimator that cannot run."""
        samples = self.theta_s / self.sample_time_s
        if not (np.isfinite(samples) and samples >= 0 and self.tau_s > 0):
            raise ValueError(f'need theta >= 0, tau > 0 and T > 0 seconds, got {self.theta_s}, '
                             f'{self.tau_s}, {self.sample_time_s}')
        if samples > MAX_DELAY_SAMPLES:
            raise ValueError(f'dead time {self.theta_s} s is more than {MAX_DELAY_SAMPLES} '
                             f'samples of {self.sample_time_s} s')
        if not 0.0 < self.estimator_alpha <= 1.0:
            raise ValueError(f'estimator alpha must be in (0, 1], got {self.estimator_alpha}')

    @property
    def delay_samples(self) -> int:
        """Return N, the whole samples of the dead time."""
        return SampledFopdt.from_continuous(self.theta_s, self.tau_s, self.sample_time_s).delay

    @property
    def fraction(self) -> float:
        """Return f, the rest of the dead time in samples (0 <= f < 1)."""
        return SampledFopdt.from_continuous(self.theta_s, self.tau_s,
                                            self.sample_time_s).fraction

    @property
    def lag(self) -> Tuple[np.ndarray, np.ndarray]:
        """Return (num, den) of 1 / (tau s + 1)."""
        return np.array([1.0]), np.array([self.tau_s, 1.0])

    def discrete_lag(self) -> Lti:
        """Return ZOH{exp(-f T s) / (tau s + 1)} (without the N whole samples)."""
        return _weighted_pieces(self, None)[0]

    def estimator(self) -> Optional[Lti]:
        """Return F(z) = alpha z / (z - (1 - alpha)) of the module docstring; None if alpha 1."""
        alpha = self.estimator_alpha
        if alpha >= 1.0:
            return None
        keep = 1.0 - alpha
        return Lti(np.array([[keep]]), np.array([[1.0]]), np.array([[alpha * keep]]),
                   np.array([[alpha]]), self.sample_time_s)

    def in_loop(self, controller: Lti) -> Lti:
        """Return k(z) F(z): the controller behind the estimator (``controller`` if none)."""
        estimator = self.estimator()
        return controller if estimator is None else series(estimator, controller)

    def estimator_response(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """Return F(e^{j omega T}) (ones without an estimator)."""
        z = np.exp(1j * np.asarray(omega_rad_s, dtype=float) * self.sample_time_s)
        alpha = self.estimator_alpha
        return np.asarray(alpha * z / (z - (1.0 - alpha)))

    def weighted_responses(self, weights: Weights, omega_rad_s: np.ndarray
                           ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Return P, Q_I, Q_O, Q_IO of the module docstring at z = exp(j omega T).

        Each distinct frequency is evaluated once (the rows of a grid shared by K loops).
        """
        omega = np.asarray(omega_rad_s, dtype=float)
        delay = np.exp(-1j * omega * self.sample_time_s * self.delay_samples)
        distinct, where = np.unique(omega, return_inverse=True)
        pieces = _stacked_pieces(self, weights).response(distinct)[:, :, 0][where.ravel()]
        p, q_i, q_o, q_io = (delay * pieces[:, k].reshape(omega.shape) for k in range(4))
        return p, q_i, q_o, q_io

    def nominal_response(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """Return P(e^{j omega T}) alone: z^-N ZOH{exp(-f T s) / (tau s + 1)}."""
        omega = np.asarray(omega_rad_s, dtype=float)
        delay = np.exp(-1j * omega * self.sample_time_s * self.delay_samples)
        return np.asarray(delay * self.discrete_lag().response(omega.ravel())[:, 0, 0].reshape(
            omega.shape))


def series(first: Lti, second: Lti) -> Lti:
    """Return second first of two SISO systems of one sample time (the input enters first)."""
    a1, b1, c1, d1 = first
    a2, b2, c2, d2 = second
    n1, n2 = a1.shape[0], a2.shape[0]
    a = np.zeros((n1 + n2, n1 + n2))
    a[:n1, :n1], a[n1:, :n1], a[n1:, n1:] = a1, b2 @ c1, a2
    return Lti(a, np.vstack([b1, b2 @ d1]), np.hstack([d2 @ c1, c2]), d2 @ d1, first.dt)


@lru_cache(maxsize=64)
def _weighted_pieces(plant: SampledPlant,
                     weights: Optional[Weights]) -> Tuple[Lti, ...]:
    """Return ZOH{p}, ZOH{w_I p}, ZOH{w_O p}, ZOH{w_O w_I p} (cached: searches reuse them)."""
    if weights is None:
        return (zoh(*plant.lag, plant.sample_time_s, plant.fraction),)
    w_i, w_o = weights.w_i.num_den(), weights.w_o.num_den()
    pieces = (_polymul(plant.lag), _polymul(w_i, plant.lag), _polymul(w_o, plant.lag),
              _polymul(w_o, w_i, plant.lag))
    return tuple(zoh(num, den, plant.sample_time_s, plant.fraction) for num, den in pieces)


@lru_cache(maxsize=64)
def _stacked_pieces(plant: SampledPlant, weights: Weights) -> Lti:
    """Return the four weighted pieces as one system with four outputs (one evaluation)."""
    pieces = _weighted_pieces(plant, weights)
    n = sum(piece.order for piece in pieces)
    a, b, c = np.zeros((n, n)), np.zeros((n, 1)), np.zeros((len(pieces), n))
    start = 0
    for row, piece in enumerate(pieces):
        stop = start + piece.order
        a[start:stop, start:stop], b[start:stop], c[row, start:stop] = piece.a, piece.b, piece.c
        start = stop
    d = np.array([[float(piece.d[0, 0])] for piece in pieces])
    return Lti(a, b, c, d, plant.sample_time_s)


def sampled_closed_loop(plant: SampledPlant, controller: Lti, weights: Weights,
                        omega_rad_s: np.ndarray) -> np.ndarray:
    """
    Return the sampled loop's M(e^{j omega T}) of the module docstring, shape (N, 3, 3).

    ``controller`` is the sigma = 1 mode controller k(z) as the node runs it: a discrete
    :class:`cd_core.lti.Lti` at the plant's sample time (a continuous one is refused).
    """
    omega = np.asarray(omega_rad_s, dtype=float)
    m: np.ndarray = sampled_closed_loops(plant, [controller], weights, omega.ravel()[None])[0]
    return m


def sampled_closed_loops(plant: SampledPlant, controllers: Sequence[Lti], weights: Weights,
                         omega_rad_s: np.ndarray) -> np.ndarray:
    """
    Return M of K controllers at once: frequencies (K, P) rad/s (row k for controller k).

    Returns shape (K, P, 3, 3); every controller as in :func:`sampled_closed_loop`.
    """
    for controller in controllers:
        controller.require_discrete(plant.sample_time_s, 'the mode controller')
    omega = np.asarray(omega_rad_s, dtype=float).reshape(len(controllers), -1)
    p, q_i, q_o, q_io = plant.weighted_responses(weights, omega)
    k = controller_responses(controllers, omega) * plant.estimator_response(omega)
    w_p = weights.w_p(1j * omega)
    sens = 1.0 / (1.0 + p * k)
    ks = k * sens
    rows = ((-ks * q_i, -ks, ks), (q_io - q_o * ks * q_i, -q_o * ks, q_o * ks),
            (w_p * sens * q_i, w_p * sens, -w_p * sens))
    m = np.empty(omega.shape + (3, 3), dtype=complex)
    for r, row in enumerate(rows):
        for col, entry in enumerate(row):
            m[..., r, col] = entry
    return m


def closed_loop_matrix(plant: SampledPlant, controller: Lti) -> np.ndarray:
    """
    Return the state matrix of the sampled closed loop (lag, N delay states, controller states).

    The loop is u = k (r - y), y[k] = C_p x_p[k], x_p driven by u delayed N samples.
    """
    controller.require_discrete(plant.sample_time_s, 'the mode controller')
    return loop_matrix(plant.discrete_lag(), plant.delay_samples, plant.in_loop(controller))


def loop_matrix(lag: Lti, n_delay: int, controller: Lti) -> np.ndarray:
    """
    Return the closed-loop state matrix of u = -k y with y = z^-n_delay lag(z) u.

    ``lag``: a strictly proper discrete plant (lag states first), ``controller`` k(z) at the
    same sample time.
    """
    controller.require_discrete(lag.dt, 'the mode controller')
    lag_b, lag_c = lag.b[:, 0], lag.c[0]
    k_b, k_c, k_d = controller.b[:, 0], controller.c[0], float(controller.d[0, 0])
    q = controller.order
    n = lag.order + n_delay + q
    a = np.zeros((n, n))
    a[:lag.order, :lag.order] = lag.a
    # The delay line: the lag is driven by the oldest delayed input (or by u itself if N = 0).
    d0 = lag.order
    k0 = d0 + n_delay
    # u = C_k x_k - D_k y,  y = C_p x_p  (error = -y for the homogeneous loop)
    u_row = np.zeros(n)
    u_row[k0:] = k_c
    u_row[:lag.order] -= k_d * lag_c
    if n_delay == 0:
        a[:lag.order, :] += np.outer(lag_b, u_row)
    else:
        a[:lag.order, d0 + n_delay - 1] += lag_b
        a[d0, :] = u_row
        a[d0 + 1:k0, d0:k0 - 1] = np.eye(n_delay - 1)
    a[k0:, k0:] = controller.a
    a[k0:, :lag.order] -= np.outer(k_b, lag_c)
    return a


def closed_loop_poles(plant: SampledPlant, controller: Lti) -> np.ndarray:
    """Return the eigenvalues of the sampled closed loop (:func:`closed_loop_matrix`)."""
    return np.linalg.eigvals(closed_loop_matrix(plant, controller))


def spectral_radius(plant: SampledPlant, controller: Lti) -> float:
    """Return max |pole| of the sampled closed loop: < 1 is nominal stability."""
    return float(np.max(np.abs(closed_loop_poles(plant, controller))))


def spectral_radii(plant: SampledPlant, controllers: Sequence[Lti]) -> np.ndarray:
    """
    Return max |pole| of the sampled closed loops of many controllers, shape (K,).

    Controllers with the same realization share one eigenvalue problem; those of one order are
    solved in one batched call.
    """
    out = np.empty(len(controllers))
    unique: Dict[Tuple[int, bytes], List[int]] = {}
    for i, controller in enumerate(controllers):
        key = b''.join(np.ascontiguousarray(m).tobytes() for m in controller)
        unique.setdefault((controller.order, key), []).append(i)
    by_order: Dict[int, List[List[int]]] = {}
    for (order, _), rows in unique.items():
        by_order.setdefault(order, []).append(rows)
    for groups in by_order.values():
        mats = np.stack([closed_loop_matrix(plant, controllers[rows[0]]) for rows in groups])
        radii = np.max(np.abs(np.linalg.eigvals(mats)), axis=-1)
        for rows, radius in zip(groups, radii):
            out[rows] = radius
    return out
