"""
The per-mode IMC controllers of the SVD controller, seed eq. (29)-(31), and their discretization.

Sign convention (one for the whole package): each mode controller acts on the mode error
``e_mode = U^T (y_target - y)`` (target minus measured, in mode coordinates) and its output is
the actuator move in mode coordinates, ``u = V u_mode``. With y = sigma_i p(s) u_mode for mode i
this is ordinary negative feedback, so every gain below is positive.

IMC-PI, eq. (31), for sigma_i > epsilon::

    k_i(s) = tau / (lambda sigma_i) (1 + 1 / (tau s))

IMC-PID, eq. (29)-(30)::

    k_i(s) = K / sigma_i (1 + tau_D s + 1 / (tau_I s)) / (tau_F s + 1),
    K = (2 tau + theta) / (2 (lambda + theta)), tau_I = tau + theta / 2,
    tau_D = tau theta / (2 tau + theta), tau_F = lambda theta / (2 (lambda + theta)).

k_i = 0 for sigma_i <= epsilon (uncontrolled modes). Times in seconds, s in rad/s.

Discretization at the sample time T: the step-invariant (zero-order-hold equivalent) transform,
realized in partial fractions so that every piece is exact. The integrator becomes the pure sum
x[k+1] = x[k] + T e[k] (its pole is exactly z = 1, so the discrete DC gain is infinite and offset
is removed exactly, with no round-off drift from a matrix exponential), and the PID's filtered
part becomes the exact first-order lag x[k+1] = exp(-T/tau_F) x[k] + tau_F (1 - exp(-T/tau_F))
e[k]. Why step invariance: the controller sees a sampled, held error, and the step-invariant
controller's response to a held step equals the continuous controller's step response at every
t = kT (for PI: K_c (1 + kT/tau_I) exactly), which is the property the tests check; it keeps the
proportional feedthrough undelayed (backward Euler would add T/tau_I to the first move, Tustin
T/(2 tau_I)). The price is the usual half-sample lag of any held signal, which the robust design
has ample margin for at T = 20 s against theta = 120 s.
"""

from dataclasses import dataclass
from typing import Tuple

from cd_core.lti_bank import SisoBank
from cd_design.mu import fopdt_response
import numpy as np
from numpy.typing import ArrayLike

__all__ = ['IMC_FORMS', 'ImcParameters', 'controller_response', 'discretize_imc',
           'imc_mode_bank', 'imc_parameters', 'loop_response', 'scaled_mode_bank']

#: The low-order controller forms of section 4.1.
IMC_FORMS = ('pi', 'pid')


@dataclass(frozen=True)
class ImcParameters:
    """
    The IMC controller of one mode with sigma_i = 1: k_i(s) = k(s) / sigma_i.

    Attributes
    ----------
    form : str
        ``pi`` (eq. 31) or ``pid`` (eq. 29-30).
    lambda_s, theta_s, tau_s : float
        IMC filter time constant, dead time and time constant of p(s), seconds.
    gain : float
        K_c = tau/lambda (PI) or (2 tau + theta)/(2 (lambda + theta)) (PID), dimensionless for
        sigma = 1 (the mode gain is gain / sigma_i, in actuator units per profile unit).
    tau_i_s, tau_d_s, tau_f_s : float
        Integral, derivative and filter time constants, seconds (tau_d = tau_f = 0 for PI).

    """

    form: str
    lambda_s: float
    theta_s: float
    tau_s: float
    gain: float
    tau_i_s: float
    tau_d_s: float
    tau_f_s: float

    @property
    def order(self) -> int:
        """Return the state order of one mode controller (1 for PI, 2 for PID)."""
        return 1 if self.form == 'pi' else 2


def imc_parameters(form: str, lambda_s: float, theta_s: float, tau_s: float) -> ImcParameters:
    """
    Return the IMC tuning of eq. (29)-(31) for lambda, theta, tau in seconds.

    Raises
    ------
    ValueError
        For an unknown form, lambda <= 0, theta < 0 or tau <= 0.

    """
    if form not in IMC_FORMS:
        raise ValueError(f"controller form '{form}' is unknown (use one of {IMC_FORMS})")
    lam, theta, tau = float(lambda_s), float(theta_s), float(tau_s)
    if not (np.isfinite(lam) and lam > 0):
        raise ValueError(f'lambda must be a finite number of seconds > 0, got {lambda_s}')
    if not (np.isfinite(theta) and theta >= 0 and np.isfinite(tau) and tau > 0):
        raise ValueError(f'need theta >= 0 and tau > 0 seconds, got {theta_s}, {tau_s}')
    if form == 'pi':
        return ImcParameters('pi', lam, theta, tau, tau / lam, tau, 0.0, 0.0)
    return ImcParameters('pid', lam, theta, tau, (2 * tau + theta) / (2 * (lam + theta)),
                         tau + theta / 2, tau * theta / (2 * tau + theta),
                         lam * theta / (2 * (lam + theta)))


def controller_response(params: ImcParameters, omega_rad_s: np.ndarray,
                        sigma: ArrayLike = 1.0, epsilon: float = 0.0) -> np.ndarray:
    """
    Return k_i(j omega) of eq. (29)/(31), vectorized over modes and frequencies.

    Parameters
    ----------
    params : ImcParameters
        The tuning (for sigma = 1).
    omega_rad_s : array_like
        Frequencies in rad/s, shape (N,).
    sigma : array_like
        Singular values, scalar or shape (r,).
    epsilon : float
        Modes with sigma <= epsilon get k = 0.

    Returns
    -------
    numpy.ndarray
        Shape sigma.shape + omega.shape (complex).

    """
    s = 1j * np.asarray(omega_rad_s, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    base = params.gain * (1.0 + params.tau_d_s * s + 1.0 / (params.tau_i_s * s))
    base = base / (params.tau_f_s * s + 1.0)
    active = sigma > epsilon
    inverse = np.divide(1.0, sigma, out=np.zeros_like(sigma), where=active)
    return np.asarray(np.multiply.outer(inverse, base))


def loop_response(params: ImcParameters, omega_rad_s: np.ndarray) -> np.ndarray:
    """
    Return L(j omega) = sigma_i p k_i of a controlled mode (independent of sigma_i).

    For the FOPDT p(s) of eq. (28) this is exp(-theta s)/(lambda s) for PI and
    exp(-theta s)(theta s/2 + 1)/((lambda + theta) s (tau_F s + 1)) for PID (Corollary 8).
    """
    p = fopdt_response(params.theta_s, params.tau_s, 1j * np.asarray(omega_rad_s, dtype=float))
    return np.asarray(p * controller_response(params, omega_rad_s))


def discretize_imc(params: ImcParameters, sample_time_s: float
                   ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """
    Return the step-invariant discrete (A, B, C, D) of k(s) (sigma = 1), see the module notes.

    PI: k(s) = K_c + (K_c/tau_I)/s gives A = [1], B = [T], C = [K_c/tau_I], D = K_c.
    PID: k(s) = K (tau_D/tau_F + (1/tau_I)/s + c_f/(s + 1/tau_F)) with the residue
    c_f = -(tau_I tau_D/tau_F^2 - tau_I/tau_F + 1)/(tau_I), realized as a pure sum and an exact
    lag: A = diag(1, exp(-T/tau_F)), B = [T, tau_F (1 - exp(-T/tau_F))], C = K [1/tau_I, c_f],
    D = K tau_D/tau_F. With theta = 0 the PID reduces to a PI with gain K (tau_F = 0).
    """
    period = float(sample_time_s)
    if not (np.isfinite(period) and period > 0):
        raise ValueError(f'sample time must be > 0 seconds, got {sample_time_s}')
    k, ti, td, tf = params.gain, params.tau_i_s, params.tau_d_s, params.tau_f_s
    if params.form == 'pi':
        return np.array([[1.0]]), np.array([period]), np.array([k / ti]), float(k)
    if tf <= 0.0:  # PID with theta = 0 is a PI (tau_D = tau_F = 0), padded to order 2
        return np.diag([1.0, 0.0]), np.array([period, 0.0]), np.array([k / ti, 0.0]), float(k)
    residue = -(ti * td / tf ** 2 - ti / tf + 1.0) / ti
    pole = np.exp(-period / tf)
    a = np.diag([1.0, pole])
    b = np.array([period, tf * (1.0 - pole)])
    c = k * np.array([1.0 / ti, residue])
    return a, b, c, float(k * td / tf)


def imc_mode_bank(params: ImcParameters, sigma: np.ndarray, controlled: np.ndarray,
                  sample_time_s: float) -> SisoBank:
    """
    Return the discrete bank of all r mode controllers (zero rows for uncontrolled modes).

    Parameters
    ----------
    params : ImcParameters
        The sigma = 1 tuning; mode i gets C / sigma_i and D / sigma_i (eq. 25, 37).
    sigma : array_like
        Singular values, shape (r,).
    controlled : array_like
        Boolean mask, shape (r,); False rows are all zero (output 0, state held at 0).
    sample_time_s : float
        T in seconds.

    """
    a, b, c, d = discretize_imc(params, sample_time_s)
    return scaled_mode_bank(a, b, c, d, sigma, controlled, sample_time_s)


def scaled_mode_bank(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: float,
                     sigma: np.ndarray, controlled: np.ndarray, sample_time_s: float) -> SisoBank:
    """
    Return the bank k_i = k / sigma_i (eq. 25) of one sigma = 1 discrete controller (A, B, C, D).

    B and C are vectors of the controller's order q; uncontrolled modes get all-zero rows.

    Raises
    ------
    ValueError
        When sigma and the mask differ in shape, or a controlled mode has sigma <= 0.

    """
    sigma = np.asarray(sigma, dtype=float)
    controlled = np.asarray(controlled, dtype=bool)
    if sigma.shape != controlled.shape or sigma.ndim != 1:
        raise ValueError(f'sigma {sigma.shape} and controlled {controlled.shape} must be (r,)')
    if np.any(sigma[controlled] <= 0):
        raise ValueError('a controlled mode needs sigma > 0')
    a, b, c = (np.asarray(x, dtype=float) for x in (a, b, c))
    inverse = np.divide(1.0, sigma, out=np.zeros(sigma.size), where=controlled)
    on = controlled.astype(float)
    return SisoBank(on[:, None, None] * a[None], on[:, None] * b.ravel()[None],
                    inverse[:, None] * c.ravel()[None], inverse * float(d), sample_time_s)
