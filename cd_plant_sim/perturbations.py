"""
Model perturbations of the paper's robustness tests (seed section 5.2, 5.4; Figs. 9-11).

The true plant is (I + w_O Delta_O) P (I + w_I Delta_I) with the uncertainty weights of
eq. (46)-(47), w_I(s) = w_O(s) = 0.1 (600 s + 1) / (60 s + 1) (s in rad/s):

- ``pade_delay``: Delta_I = Delta_O = the 3rd-order Pade approximation of a 2 min delay, times I
  (Fig. 9);
- ``neg_pade_delay``: minus that (Fig. 10);
- ``full_block_random``: Delta_I (n x n) and Delta_O (m x m) constant random matrices of
  spectral norm 1 (Fig. 11).

The scalar dynamic parts are discretized with a zero-order hold at the plant's sample time;
that is exact for the piecewise-constant actuator signal and an approximation for the output
signal, good far below the Nyquist frequency (tested).
"""

from dataclasses import dataclass
from typing import Optional, Tuple

from cd_core.lti_bank import SisoBank
import numpy as np

__all__ = ['PAPER_PERTURBATION_DELAY_S', 'Perturbation', 'PerturbationWeight', 'UNCERTAINTIES',
           'frequency_response', 'make_perturbation', 'pade3', 'random_unit_norm_matrix']

UNCERTAINTIES = ('none', 'pade_delay', 'neg_pade_delay', 'full_block_random')
#: The delay whose Pade approximation perturbs the plant in Figs. 9 and 10: 2 min.
PAPER_PERTURBATION_DELAY_S = 120.0


def pade3(delay_s: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the (3, 3) Pade approximation of exp(-delay s) as (num, den) in s (rad/s).

    num(s) = 1 - x/2 + x^2/10 - x^3/120, den(s) = 1 + x/2 + x^2/10 + x^3/120, x = delay s.
    """
    t = float(delay_s)
    num = np.array([-t ** 3 / 120.0, t ** 2 / 10.0, -t / 2.0, 1.0])
    den = np.array([t ** 3 / 120.0, t ** 2 / 10.0, t / 2.0, 1.0])
    return num, den


@dataclass(frozen=True)
class PerturbationWeight:
    """
    The multiplicative uncertainty weight w(s) = k0 (T1 s + 1) / (T2 s + 1), eq. (46)-(47).

    Attributes
    ----------
    low_frequency_gain : float
        k0 = w(0): 0.1 (10 % uncertainty at steady state) in the paper.
    zero_time_constant_s, pole_time_constant_s : float
        T1 = 600 s (10 min) and T2 = 60 s (1 min): w reaches 1 at high frequency.

    """

    low_frequency_gain: float = 0.1
    zero_time_constant_s: float = 600.0
    pole_time_constant_s: float = 60.0

    def num_den(self) -> Tuple[np.ndarray, np.ndarray]:
        """Return (num, den) of w(s), s in rad/s."""
        return (self.low_frequency_gain * np.array([self.zero_time_constant_s, 1.0]),
                np.array([self.pole_time_constant_s, 1.0]))

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """Return w(s) at complex s (rad/s)."""
        num, den = self.num_den()
        return np.polyval(num, s) / np.polyval(den, s)


@dataclass
class Perturbation:
    """
    A perturbed plant's input and output multipliers, as discrete banks and static matrices.

    ``apply_input(u)`` returns (I + w_I Delta_I) u and ``apply_output(z)`` returns
    (I + w_O Delta_O) z, one sample at a time, advancing their filters.
    """

    name: str
    input_bank: Optional[SisoBank] = None
    output_bank: Optional[SisoBank] = None
    input_matrix: Optional[np.ndarray] = None
    output_matrix: Optional[np.ndarray] = None

    def apply_input(self, u: np.ndarray) -> np.ndarray:
        """Return the perturbed plant input for the realized actuator profile u."""
        if self.input_bank is None:
            return u
        return u + self._mix(self.input_bank.step(u), self.input_matrix)

    def apply_output(self, z: np.ndarray) -> np.ndarray:
        """Return the perturbed plant output for the nominal output z."""
        if self.output_bank is None:
            return z
        return z + self._mix(self.output_bank.step(z), self.output_matrix)

    @staticmethod
    def _mix(filtered: np.ndarray, matrix: Optional[np.ndarray]) -> np.ndarray:
        return filtered if matrix is None else matrix @ filtered

    def steady_state_gain(self, nominal: np.ndarray) -> np.ndarray:
        """
        Return the true plant's steady-state gain (I + w_O(0) Delta_O) P (I + w_I(0) Delta_I).

        Parameters
        ----------
        nominal : numpy.ndarray
            The nominal P_CD (m x n).

        """
        gain = np.asarray(nominal, dtype=float)
        for bank, matrix, side in ((self.input_bank, self.input_matrix, 'input'),
                                   (self.output_bank, self.output_matrix, 'output')):
            if bank is None:
                continue
            dc = float(np.real(frequency_response(bank, np.zeros(1))[0]))  # z = 1
            size = gain.shape[1] if side == 'input' else gain.shape[0]
            multiplier = np.eye(size) + dc * (np.eye(size) if matrix is None else matrix)
            gain = gain @ multiplier if side == 'input' else multiplier @ gain
        return gain

    def reset(self) -> None:
        """Zero the filter states."""
        for bank in (self.input_bank, self.output_bank):
            if bank is not None:
                bank.reset()


def random_unit_norm_matrix(size: int, rng: np.random.Generator) -> np.ndarray:
    """Return a size x size Gaussian random matrix scaled to spectral norm 1."""
    matrix = rng.standard_normal((size, size))
    return matrix / np.linalg.norm(matrix, 2)


def make_perturbation(name: str, n_actuators: int, n_lanes: int, sample_time_s: float,
                      rng: np.random.Generator,
                      weight: PerturbationWeight = PerturbationWeight(),
                      delay_s: float = PAPER_PERTURBATION_DELAY_S) -> Perturbation:
    """
    Build one of :data:`UNCERTAINTIES` for a plant of n actuators and m lanes.

    Parameters
    ----------
    name : str
        ``none``, ``pade_delay``, ``neg_pade_delay`` or ``full_block_random``.
    n_actuators, n_lanes : int
        Plant sizes n and m.
    sample_time_s : float
        Plant sample time T in seconds.
    rng : numpy.random.Generator
        Source of the random matrices of ``full_block_random`` (deterministic per seed).
    weight : PerturbationWeight
        w_I = w_O; the paper's by default.
    delay_s : float
        Delay of the Pade perturbations, 120 s in the paper.

    Raises
    ------
    ValueError
        For an unknown name.

    """
    if name not in UNCERTAINTIES:
        raise ValueError(f"uncertainty '{name}' is unknown; use one of {', '.join(UNCERTAINTIES)}")
    if name == 'none':
        return Perturbation(name)
    w_num, w_den = weight.num_den()
    if name in ('pade_delay', 'neg_pade_delay'):
        p_num, p_den = pade3(delay_s)
        sign = -1.0 if name == 'neg_pade_delay' else 1.0
        num, den = sign * np.polymul(w_num, p_num), np.polymul(w_den, p_den)
        return Perturbation(name,
                            input_bank=SisoBank.replicate(num, den, n_actuators, sample_time_s),
                            output_bank=SisoBank.replicate(num, den, n_lanes, sample_time_s))
    return Perturbation(name,
                        input_bank=SisoBank.replicate(w_num, w_den, n_actuators, sample_time_s),
                        output_bank=SisoBank.replicate(w_num, w_den, n_lanes, sample_time_s),
                        input_matrix=random_unit_norm_matrix(n_actuators, rng),
                        output_matrix=random_unit_norm_matrix(n_lanes, rng))


def frequency_response(bank: SisoBank, omega_rad_s: np.ndarray, channel: int = 0) -> np.ndarray:
    """Return one channel's discrete frequency response at e^{j omega T}."""
    z = np.exp(1j * np.asarray(omega_rad_s) * bank.sample_time_s)
    a, b, c, d = bank.a[channel], bank.b[channel], bank.c[channel], bank.d[channel]
    eye = np.eye(bank.order)
    return np.array([c @ np.linalg.solve(zi * eye - a, b) + d for zi in z])
