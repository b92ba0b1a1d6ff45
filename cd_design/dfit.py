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
sqrt(weight) (log|d(j omega)| - log d_target), with an analytic Jacobian, solved by
``scipy.optimize.least_squares`` (trust-region reflective, corners within three decades of the
grid) from several starts: corner frequencies where the data's log slope bends most (a rising
slope marks a zero, a falling one a pole), with every assignment of the odd root and real or
resonant pairs; the best fit of order n - 1 plus a pole-zero pair at its largest error; and a
few seeded random starts. The problem is not convex: this is a careful local search, not a
global guarantee. Orders 0..max are fitted and the lowest within 1 % of the
best cost is kept.

Why not a linear (Levy / Sanathanan-Koerner) fit of |d|^2 followed by spectral factorization: the
D-scales here span 1e-4..1e2 rad/min (six decades of frequency, up to twelve in |d|^2 as a
polynomial in omega^2), where a monomial basis is numerically hopeless, and the linear fit neither
minimizes the log error nor guarantees |d|^2 >= 0 on the axis. Why not SLICOT's SB10YD (wrapped by
slycot as ``sb10yd``, the routine behind the old mu-toolbox ``fitsys``, the one maintained
library routine for this): it fits *complex* data, so a minimum-phase phase must first be
synthesized from the magnitude (Bode's gain-phase integral on a finite grid, with end effects),
and it fits real and imaginary parts, not the log magnitude. ``test/test_design_dk.py`` runs that
comparison (``fit_with_sb10yd``, outside the production path): on the paper problem's D-scales
its RMS log errors are 0.16 and 0.09 against 0.08 and 0.006 here, and it does not recover an
exact 3rd-order d(s) (RMS 0.25; here 1e-15).
"""

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np
from scipy.optimize import least_squares

__all__ = ['DFit', 'fit_d_scale']

#: Corner frequencies may lie this far (natural log: three decades) outside the fitted grid.
_CORNER_MARGIN = np.log(1000.0)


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
        """Return the zeros of d(s) in rad/s, all with negative real part."""
        return np.roots(self.num) if self.order else np.zeros(0, complex)

    @property
    def poles(self) -> np.ndarray:
        """Return the poles of d(s) in rad/s, all with negative real part."""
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
        if self.order == 0:
            return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array(
                [[num[0] / den[0]]])
        from scipy import signal  # tf2ss: the controller canonical form
        a, b, c, d = signal.tf2ss(num, den)
        return a, b, c, d


def _sections(order: int) -> Tuple[int, int]:
    """Return (quadratic sections, first-order sections) of a polynomial of degree ``order``."""
    return order // 2, order % 2


def _log_poly_mag(x: np.ndarray, params: np.ndarray, order: int
                  ) -> Tuple[np.ndarray, np.ndarray]:
    """Return log|prod q(j x / w)| of one polynomial and its derivatives in the parameters."""
    n_quad, n_lin = _sections(order)
    out = np.zeros_like(x)
    jac = np.zeros((x.size, order))
    for j in range(n_quad):
        w, zeta = np.exp(params[2 * j]), np.exp(params[2 * j + 1])
        r2 = (x / w) ** 2
        g = (1.0 - r2) ** 2 + 4.0 * zeta * zeta * r2
        out += 0.5 * np.log(g)
        jac[:, 2 * j] = (2.0 * r2 * (1.0 - r2) - 4.0 * zeta * zeta * r2) / g  # d / d log w
        jac[:, 2 * j + 1] = 4.0 * zeta * zeta * r2 / g                         # d / d log zeta
    if n_lin:
        r2 = (x / np.exp(params[2 * n_quad])) ** 2
        out += 0.5 * np.log1p(r2)
        jac[:, 2 * n_quad] = -r2 / (1.0 + r2)
    return out, jac


def _unpack(theta: np.ndarray, order: int) -> Tuple[float, np.ndarray, np.ndarray]:
    """Split theta into log k, numerator and denominator parameters (``order`` each)."""
    return theta[0], theta[1:1 + order], theta[1 + order:1 + 2 * order]


def _model_and_jacobian(theta: np.ndarray, x: np.ndarray,
                        order: int) -> Tuple[np.ndarray, np.ndarray]:
    """Return log|d(j x)| and its Jacobian in theta."""
    log_k, zpar, ppar = _unpack(theta, order)
    zval, zjac = _log_poly_mag(x, zpar, order)
    pval, pjac = _log_poly_mag(x, ppar, order)
    return log_k + zval - pval, np.hstack([np.ones((x.size, 1)), zjac, -pjac])


def _model(theta: np.ndarray, x: np.ndarray, order: int) -> np.ndarray:
    """Return log|d(j x)|."""
    return _model_and_jacobian(theta, x, order)[0]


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


def _section_options(corners: Sequence[float], order: int) -> List[List[float]]:
    """Return parameter options of one polynomial whose roots sit at the given log corners."""
    corners = sorted(corners)
    n_quad, n_lin = _sections(order)
    options = []
    for lin in (range(len(corners)) if n_lin else [-1]):
        rest = [c for i, c in enumerate(corners) if i != lin]
        for resonant in (False, True):
            out = []
            for j in range(n_quad):
                a, b = rest[2 * j], rest[2 * j + 1]
                zeta = 0.5 if resonant else np.cosh(0.5 * (b - a))  # (e^a + e^b) / 2 e^(a+b)/2
                out += [0.5 * (a + b), np.log(zeta)]
            if n_lin:
                out += [corners[lin]]
            options.append(out)
            if not n_quad:
                break
    return options


def _starts(logx: np.ndarray, target: np.ndarray, weight: np.ndarray, order: int,
            n_random: int) -> List[np.ndarray]:
    """Return starting points: corners where the data's slope changes most, every pairing."""
    log_k0 = float(np.sum(weight * target) / np.sum(weight))
    slope = np.gradient(target, logx)
    bend = np.gradient(slope, logx)
    corners: List[float] = []
    for value in logx[np.argsort(-np.abs(bend))]:  # the strongest bends, 0.5 decade apart
        if all(abs(value - c) > 1.15 for c in corners):
            corners.append(float(value))
        if len(corners) >= 2 * order:
            break
    while len(corners) < 2 * order:
        corners.append(float(logx[0] + (logx[-1] - logx[0]) * len(corners) / (2 * order)))
    # A zero raises the slope at its corner, a pole lowers it.
    rising = [c for c in corners if np.interp(c, logx, bend) > 0]
    falling = [c for c in corners if c not in rising]
    zc, pc = (rising + falling)[:order], (falling + rising)[:order]
    if len(rising) > order:
        zc, pc = rising[:order], rising[order:] + falling
    z_opts, p_opts = _section_options(zc, order), _section_options(pc, order)
    starts = [np.array([log_k0] + zo + po) for zo in z_opts for po in p_opts[:2]]
    starts += [np.array([log_k0] + zo + po) for zo in z_opts[:2] for po in p_opts[2:]]
    for zs, ps in ((corners[:order], corners[order:]), (corners[order:], corners[:order])):
        starts.append(np.array([log_k0] + _section_options(zs, order)[0]
                               + _section_options(ps, order)[0]))

    rng = np.random.default_rng(12345)
    zeta_slots = np.array(([False, True] * (order // 2) + [False] * (order % 2)) * 2)
    for _ in range(n_random):  # random corners in the band, random damping 0.2..1.5
        start = np.concatenate([[log_k0 + rng.normal(0.0, 0.5)],
                                rng.uniform(logx[0], logx[-1], 2 * order)])
        start[1:][zeta_slots] = np.log(rng.uniform(0.2, 1.5, np.count_nonzero(zeta_slots)))
        starts.append(start)
    return starts


def _extend(theta: np.ndarray, order: int, z_new: float, p_new: float,
            resonant: bool) -> np.ndarray:
    """Return the order + 1 parameters of theta (order ``order``) with one more zero and pole."""
    log_k, zpar, ppar = _unpack(theta, order)

    def grow(par: np.ndarray, new: float) -> List[float]:
        values = [float(p) for p in par]
        if order % 2 == 0:  # only quadratics so far: append a first-order section
            return values + [new]
        old = values.pop()  # merge the first-order section and the new root into a quadratic
        zeta = 0.5 if resonant else float(np.cosh(0.5 * (new - old)))
        return values + [0.5 * (old + new), float(np.log(zeta))]

    return np.array([log_k] + grow(zpar, z_new) + grow(ppar, p_new))


def _greedy_starts(logx: np.ndarray, target: np.ndarray, weight: np.ndarray,
                   previous: np.ndarray, order: int) -> List[np.ndarray]:
    """Return starts of order + 1: the previous fit plus a pole-zero pair at its worst error."""
    err = target - _model(previous, np.exp(logx), order)
    u0 = logx[int(np.argmax(weight * np.abs(err)))]
    up = err[int(np.argmax(weight * np.abs(err)))] > 0
    starts = []
    for delta in (0.3, 1.0, 2.3):
        z, p = (u0 - delta, u0 + delta) if up else (u0 + delta, u0 - delta)
        for resonant in ((False, True) if order % 2 else (False,)):
            starts.append(_extend(previous, order, z, p, resonant))
            starts.append(_extend(previous, order, p, z, resonant))
    return starts


def _fit_order(logx: np.ndarray, target: np.ndarray, weight: np.ndarray, order: int,
               n_random: int,
               previous: Optional[np.ndarray] = None) -> Tuple[np.ndarray, float]:
    """Return (theta, cost) of the best log-magnitude fit of one order (``previous``: n - 1)."""
    sw = np.sqrt(weight)
    x = np.exp(logx)
    if order == 0:
        log_k = float(np.sum(weight * target) / np.sum(weight))
        return np.array([log_k]), 0.5 * float(np.sum(weight * (target - log_k) ** 2))

    def residual(theta: np.ndarray) -> np.ndarray:
        return np.asarray(sw * (_model(theta, x, order) - target))

    def jacobian(theta: np.ndarray) -> np.ndarray:
        return np.asarray(sw[:, None] * _model_and_jacobian(theta, x, order)[1])

    # Corner frequencies within three decades of the grid, log zeta in [-6, 8] (zeta to 3000:
    # a quadratic with two far-apart real roots).
    n_quad, n_lin = _sections(order)
    is_zeta = np.array([False] + ([False, True] * n_quad + [False] * n_lin) * 2)
    lower = np.where(is_zeta, -6.0, logx[0] - _CORNER_MARGIN)
    upper = np.where(is_zeta, 8.0, logx[-1] + _CORNER_MARGIN)
    lower[0], upper[0] = -np.inf, np.inf
    best = None
    starts = _starts(logx, target, weight, order, n_random)
    if previous is not None:
        starts += _greedy_starts(logx, target, weight, previous, order - 1)
    for start in starts:
        start = np.clip(start, lower + 1e-9, upper - 1e-9)
        sol = least_squares(residual, start, jac=jacobian, bounds=(lower, upper),
                            method='trf', xtol=1e-8, ftol=1e-10, gtol=1e-10, max_nfev=100)
        if best is None or sol.cost < best.cost:
            best = sol
    if best is None:
        raise ValueError(f'no start to fit a D-scale of order {order}')
    return np.asarray(best.x), float(best.cost)


def fit_d_scale(omega_rad_s: np.ndarray, magnitude: np.ndarray, max_order: int = 3,
                weight: Optional[np.ndarray] = None, n_random: int = 6,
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
    fits = [_fit_order(logx, target, wt, 0, n_random)]
    for n in range(1, int(max_order) + 1):  # each order also starts from the one below
        fits.append(_fit_order(logx, target, wt, n, n_random, fits[-1][0]))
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
