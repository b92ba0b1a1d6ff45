"""
Fit D-scale magnitudes with stable, minimum-phase transfer functions (the D-step of DK-iteration).

The D-step of DK-iteration (seed section 2, eq. 11-12) gives, at each frequency, the optimal
scale d(omega) > 0 of one uncertainty channel (``cd_design.mu.mu_upper_bound``). The next K-step
needs a transfer function d(s) with |d(j omega)| close to it that is stable and minimum phase, so
that both d(s) and 1/d(s) can be wrapped around the generalized plant (only the magnitude
matters: a unit-modulus diagonal factor does not change sigma_max(D M D^-1)).

Method: weighted nonlinear least squares on the log magnitude, with a parameterization that is
stable and minimum phase by construction. A biproper d(s) of order n is written as

    d(s) = k * prod_j q_j(s / w_j^z) / prod_j q_j(s / w_j^p),

with q(x) = x^2 + 2 zeta x + 1 (one section per pair of roots) and q(x) = x + 1 (one more when n
is odd). Every Hurwitz polynomial of degree n is such a product with w > 0 and zeta > 0 (a real
quadratic is Hurwitz iff its coefficients are positive), so optimizing over log k, log w and
log zeta searches *all* stable minimum-phase biproper fits of order n and nothing else; no
spectral factorization or root reflection is needed afterwards. The residual is
sqrt(weight) (log|d(j omega)| - log d_target), solved by ``scipy.optimize.least_squares``
(trust-region reflective) from several deterministic starts (corner frequencies spread over the
grid, where the log slope of the data changes most); each order from 0 to the requested maximum is
fitted and the lowest order within 1 % of the best cost is kept.

Why not a linear (Levy / Sanathanan-Koerner) fit of |d|^2 followed by spectral factorization: the
D-scales here span 1e-4..1e2 rad/min (six decades of frequency, up to twelve in |d|^2 as a
polynomial in omega^2), where a monomial basis is numerically hopeless, and the linear fit neither
minimizes the log error nor guarantees |d|^2 >= 0 on the axis. Why not SLICOT's SB10YD (wrapped by
slycot as ``sb10yd``, the routine behind the old mu-toolbox ``fitsys``): it fits *complex* data,
so a minimum-phase phase must first be synthesized from the magnitude (Bode's gain-phase
integral over a finite grid, with end effects), and it fits real and imaginary parts rather than
the log magnitude; the function :func:`fit_with_sb10yd` here does exactly that, for comparison
(``test/test_design_dk.py`` compares the two on a D-scale of the paper problem).
"""

from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np
from scipy.optimize import least_squares

__all__ = ['DFit', 'fit_d_scale', 'fit_with_sb10yd', 'minimum_phase_phase']

#: Bound on log(w / w_ref) and |log zeta| of the parameters (keeps the search finite).
_LOG_BOUND = 12.0


@dataclass(frozen=True, eq=False)
class DFit:
    """
    A stable, minimum-phase, biproper d(s) = num(s)/den(s) fitted to D-scale magnitudes.

    Attributes
    ----------
    num, den : numpy.ndarray
        Polynomial coefficients in s (s in rad/s), highest power first, equal degree.
    rms_log_error : float
        Weighted RMS of log|d(j omega)| - log d_target over the fitted grid (natural log).
    max_log_error : float
        Largest |log|d(j omega)| - log d_target| where the weight is at least 10 % of its
        maximum.

    """

    num: np.ndarray
    den: np.ndarray
    rms_log_error: float
    max_log_error: float

    @property
    def order(self) -> int:
        """Return the order n (degree of numerator and denominator)."""
        return len(self.den) - 1

    @property
    def zeros(self) -> np.ndarray:
        """Return the zeros (rad/s), all with negative real part."""
        return np.roots(self.num) if self.order else np.zeros(0, complex)

    @property
    def poles(self) -> np.ndarray:
        """Return the poles (rad/s), all with negative real part."""
        return np.roots(self.den) if self.order else np.zeros(0, complex)

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """Return d(s) at complex s (rad/s), vectorized."""
        s = np.asarray(s, dtype=complex)
        return np.polyval(self.num, s) / np.polyval(self.den, s)

    def state_space(self, inverse: bool = False
                    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Return a controllable-canonical (A, B, C, D) of d(s), or of 1/d(s) if ``inverse``.

        Both are stable since d is stable and minimum phase; shapes (n, n), (n, 1), (1, n),
        (1, 1).
        """
        num, den = (self.den, self.num) if inverse else (self.num, self.den)
        lead = den[0]
        num, den = np.asarray(num, float) / lead, np.asarray(den, float) / lead
        n = self.order
        d = np.array([[num[0]]])
        if n == 0:
            return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), d
        a = np.zeros((n, n))
        a[0, :] = -den[1:]
        a[1:, :-1] = np.eye(n - 1)
        b = np.zeros((n, 1))
        b[0, 0] = 1.0
        c = (num[1:] - num[0] * den[1:])[None, :]
        return a, b, c, d


def _sections(order: int) -> Tuple[int, int]:
    """Return (quadratic sections, first-order sections) of a polynomial of degree ``order``."""
    return order // 2, order % 2


def _log_poly_mag(x: np.ndarray, params: np.ndarray, order: int) -> np.ndarray:
    """Return log|prod q(s / w)| at s = j x (x normalized frequency) for one polynomial."""
    n_quad, n_lin = _sections(order)
    out = np.zeros_like(x)
    for j in range(n_quad):
        w, zeta = np.exp(params[2 * j]), np.exp(params[2 * j + 1])
        r = x / w
        out += 0.5 * np.log((1.0 - r * r) ** 2 + (2.0 * zeta * r) ** 2)
    if n_lin:
        r = x / np.exp(params[2 * n_quad])
        out += 0.5 * np.log1p(r * r)
    return out


def _unpack(theta: np.ndarray, order: int) -> Tuple[float, np.ndarray, np.ndarray]:
    n_par = order + 0  # each polynomial: 2 per quadratic + 1 per linear = order parameters
    return theta[0], theta[1:1 + n_par], theta[1 + n_par:1 + 2 * n_par]


def _model(theta: np.ndarray, x: np.ndarray, order: int) -> np.ndarray:
    log_k, zpar, ppar = _unpack(theta, order)
    return log_k + _log_poly_mag(x, zpar, order) - _log_poly_mag(x, ppar, order)


def _poly(params: np.ndarray, order: int, w_ref: float) -> np.ndarray:
    """Return the coefficients (s in rad/s, DC value 1) of prod q(s / (w w_ref))."""
    n_quad, n_lin = _sections(order)
    out = np.array([1.0])
    for j in range(n_quad):
        w, zeta = np.exp(params[2 * j]) * w_ref, np.exp(params[2 * j + 1])
        out = np.polymul(out, [1.0 / w ** 2, 2.0 * zeta / w, 1.0])
    if n_lin:
        out = np.polymul(out, [1.0 / (np.exp(params[2 * n_quad]) * w_ref), 1.0])
    return out


def _starts(logx: np.ndarray, target: np.ndarray, weight: np.ndarray, order: int,
            n_random: int) -> list:
    """Return deterministic starting points: corners where the data's slope changes most."""
    log_k0 = float(np.sum(weight * target) / np.sum(weight))
    n_quad, n_lin = _sections(order)
    slope = np.gradient(target, logx)
    curvature = np.abs(np.gradient(slope, logx))
    ranked = logx[np.argsort(-curvature)]
    corners = []
    for value in ranked:  # the strongest bends, at least half a decade apart
        if all(abs(value - c) > 1.15 for c in corners):
            corners.append(float(value))
        if len(corners) >= 2 * order:
            break
    while len(corners) < 2 * order:
        corners.append(float(np.interp(len(corners) / max(2 * order - 1, 1),
                                       [0, 1], [logx[0], logx[-1]])))
    starts = []

    def build(zc: Sequence[float], pc: Sequence[float]) -> np.ndarray:
        def pars(cs: Sequence[float]) -> list:
            out = []
            for j in range(n_quad):
                out += [cs[j], np.log(0.7)]
            if n_lin:
                out += [cs[n_quad]]
            return out
        return np.array([log_k0] + pars(zc) + pars(pc), dtype=float)

    k = n_quad + n_lin
    # Assign each corner to the numerator if the slope rises there, else to the denominator.
    rising = [c for c in corners if np.interp(c, logx, np.gradient(slope, logx)) > 0]
    falling = [c for c in corners if c not in rising]
    pool_z = (rising + falling + corners)[:k]
    pool_p = (falling + rising + corners)[:k]
    starts.append(build(sorted(pool_z), sorted(pool_p)))
    starts.append(build(sorted(corners[:k]), sorted(corners[k:2 * k])))
    starts.append(build(sorted(corners[k:2 * k]), sorted(corners[:k])))
    rng = np.random.default_rng(12345)
    for _ in range(n_random):
        zc = np.sort(rng.uniform(logx[0], logx[-1], k))
        pc = np.sort(rng.uniform(logx[0], logx[-1], k))
        start = build(zc, pc)
        start[0] = log_k0 + rng.normal(0.0, 0.5)
        starts.append(start)
    return starts


def _fit_order(logx: np.ndarray, target: np.ndarray, weight: np.ndarray, order: int,
               n_random: int):
    """Return (theta, cost) of the best log-magnitude fit of one order."""
    sw = np.sqrt(weight)
    x = np.exp(logx)
    if order == 0:
        log_k = float(np.sum(weight * target) / np.sum(weight))
        return np.array([log_k]), 0.5 * float(np.sum(weight * (target - log_k) ** 2))

    def residual(theta: np.ndarray) -> np.ndarray:
        return sw * (_model(theta, x, order) - target)

    n_par = 1 + 2 * order
    lower = np.full(n_par, -_LOG_BOUND)
    upper = np.full(n_par, _LOG_BOUND)
    lower[0], upper[0] = -np.inf, np.inf
    best = None
    for start in _starts(logx, target, weight, order, n_random):
        start = np.clip(start, lower + 1e-9, upper - 1e-9)
        sol = least_squares(residual, start, bounds=(lower, upper), method='trf',
                            x_scale=1.0, xtol=1e-10, ftol=1e-12, gtol=1e-12, max_nfev=400)
        if best is None or sol.cost < best.cost:
            best = sol
    return best.x, float(best.cost)


def fit_d_scale(omega_rad_s: np.ndarray, magnitude: np.ndarray, max_order: int = 3,
                weight: Optional[np.ndarray] = None, n_random: int = 4,
                order_tolerance: float = 0.01) -> DFit:
    """
    Fit |d(j omega)| to D-scale magnitudes with a stable minimum-phase d(s) of order <= max_order.

    Parameters
    ----------
    omega_rad_s : array_like
        Frequencies, rad/s, shape (N,), positive and increasing.
    magnitude : array_like
        Target magnitudes d(omega) > 0, shape (N,) (e.g. ``MuUpperBound.d_scales[:, j]``).
    max_order : int
        Largest order tried (the seed's section 5.2: up to 3).
    weight : array_like, optional
        Non-negative weights of the log-magnitude errors, shape (N,); default uniform. DK-iteration
        uses (mu / peak mu)^4 + 1e-3, so the fit is accurate where mu is near its peak.
    n_random : int
        Random (seeded, deterministic) starts per order besides the corner-frequency starts.
    order_tolerance : float
        The lowest order whose cost is within this relative margin of the best is returned.

    Returns
    -------
    DFit
        The fit, with its weighted RMS and maximum log errors.

    """
    omega = np.asarray(omega_rad_s, dtype=float)
    mag = np.asarray(magnitude, dtype=float)
    if omega.ndim != 1 or omega.shape != mag.shape or omega.size < 2:
        raise ValueError(f'omega {omega.shape} and magnitude {mag.shape} must be (N,), N >= 2')
    if np.any(omega <= 0) or np.any(np.diff(omega) <= 0):
        raise ValueError('omega must be positive and increasing')
    if not np.all(np.isfinite(mag)) or np.any(mag <= 0):
        raise ValueError('D-scale magnitudes must be finite and positive')
    wt = np.ones_like(omega) if weight is None else np.asarray(weight, dtype=float)
    if wt.shape != omega.shape or np.any(wt < 0) or not np.any(wt > 0):
        raise ValueError('weight must be (N,), non-negative and not all zero')
    if int(max_order) < 0:
        raise ValueError(f'max_order must be >= 0, got {max_order}')
    w_ref = float(np.exp(np.mean(np.log(omega))))
    logx = np.log(omega / w_ref)
    target = np.log(mag)
    fits = [_fit_order(logx, target, wt, n, n_random) for n in range(int(max_order) + 1)]
    best_cost = min(cost for _, cost in fits)
    order = next(n for n, (_, cost) in enumerate(fits)
                 if cost <= best_cost * (1.0 + order_tolerance) + 1e-300)
    theta = fits[order][0]
    log_k, zpar, ppar = _unpack(theta, order)
    num = np.exp(log_k) * _poly(zpar, order, w_ref)
    den = _poly(ppar, order, w_ref)
    err = _model(theta, np.exp(logx), order) - target
    rms = float(np.sqrt(np.sum(wt * err ** 2) / np.sum(wt)))
    significant = wt >= 0.1 * wt.max()
    return DFit(num=num, den=den, rms_log_error=rms,
                max_log_error=float(np.max(np.abs(err[significant]))))


def minimum_phase_phase(omega_rad_s: np.ndarray, magnitude: np.ndarray) -> np.ndarray:
    """
    Return the minimum-phase phase (rad) of a magnitude by Bode's gain-phase integral.

    phi(w0) = -(1/pi) int d ln|d| / du  ln coth(|u| / 2) du, u = ln(w / w0), evaluated by the
    trapezoid rule on the (log-spaced) grid; the magnitude is taken flat beyond the grid ends.
    Used only to feed :func:`fit_with_sb10yd`, which needs complex data.
    """
    omega = np.asarray(omega_rad_s, dtype=float)
    logm = np.log(np.asarray(magnitude, dtype=float))
    u_all = np.log(omega)
    slope = np.gradient(logm, u_all)
    phase = np.empty_like(omega)
    for i, w0 in enumerate(omega):
        u = u_all - np.log(w0)
        with np.errstate(divide='ignore'):
            kernel = np.log(1.0 / np.tanh(np.abs(u) / 2.0))
        finite = np.isfinite(kernel)
        kernel[~finite] = 0.0  # the integrable log singularity at u = 0: dropped
        phase[i] = np.trapezoid(slope * kernel, u) / np.pi
    return phase


def fit_with_sb10yd(omega_rad_s: np.ndarray, magnitude: np.ndarray, order: int = 3) -> DFit:
    """
    Fit with SLICOT SB10YD (slycot ``sb10yd``, stable minimum-phase) on min-phase complex data.

    The comparison method of the module docstring; the error fields are unweighted.
    """
    from slycot import sb10yd

    omega = np.asarray(omega_rad_s, dtype=float)
    mag = np.asarray(magnitude, dtype=float)
    data = mag * np.exp(1j * minimum_phase_phase(omega, mag))
    n_fit, a, b, c, d = sb10yd(0, 1, omega.size, data.real.copy(), data.imag.copy(),
                               omega.copy(), int(order), 0.0)
    a, b, c, d = a[:n_fit, :n_fit], b[:n_fit], c[:, :n_fit], d
    den = np.poly(a) if n_fit else np.array([1.0])
    num = (np.poly(a - b @ c / d[0, 0]) * d[0, 0]) if n_fit else d[0].copy()
    fitted = np.abs(np.polyval(num, 1j * omega) / np.polyval(den, 1j * omega))
    err = np.log(fitted) - np.log(mag)
    return DFit(num=np.real(num), den=np.real(den),
                rms_log_error=float(np.sqrt(np.mean(err ** 2))),
                max_log_error=float(np.max(np.abs(err))))
