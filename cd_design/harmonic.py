"""
Exact sampled-data robustness for LTI perturbations: the harmonic (alias) form of the loop.

The node runs k(z) at the sample time T behind a zero-order hold; the true plant of one mode is
(1 + w_O Delta_O) p (1 + w_I Delta_I) with continuous, stable, linear time-invariant Delta of
H-infinity norm <= 1. Such a Delta takes independent values at the aliases
omega_j = omega + j 2 pi / T of a base frequency omega (it is not constant through the hold, as
:mod:`cd_design.sampled` assumes). With h_j = (1 - exp(-j omega_j T)) / (j omega_j) (the hold)
and p_j = p(j omega_j), the held-and-sampled perturbed plant at z = exp(j omega T) is exactly::

    P~(z) = (1 / T) sum_j h_j p_j (1 + w_O,j d_O,j)(1 + w_I,j d_I,j),   |d_x,j| <= 1,

and its nominal part is the step-invariant P(z). The loop k P~ closes through the sampler, so
det(I - M Delta) of the harmonic closed loop is (1 + k P~) / (1 + k P): the sampled loop is
robustly stable at scale r (every |d| <= r) when -(1 + k P) lies outside the Minkowski sum

    K_r = sum_j u_j (D(1, r |w_I,j|) D(1, r |w_O,j|) - 1),   u_j = k h_j p_j / T,

(D(c, rho) a disk, the product of two disks taken pointwise), plus the disk r |w_P| for robust
performance (a scalar performance block on the sampled error, as in the constant-hold analysis).
mu is 1 / (the smallest such r). The upper bound here replaces each summand by its convex hull:
the sum of hulls is convex, so the target is outside it exactly when a direction phi separates
them, <target, e^{j phi}> > H(phi, r) = sum_j h_j(phi, r), where the support h_j of a product of
two disks is a maximum over one angle (Newton to round-off from the best of 9 points on the arc
that holds it). For any phi the root r(phi) of that inequality bounds mu from above by
1 / r(phi); the best phi is found by iterating the support point onto the target.

Aliases |j| <= J are taken exactly; the rest are bounded by a disk of radius
sum_{|j|>J} |u_j| ((1 + r wbar_I)(1 + r wbar_O) - 1) with |p_j| <= 1 / (tau |omega_j|) and
wbar the largest weight magnitude beyond the first omitted alias, the sum in closed form by the
trigamma function: so the bound holds for every alias, and the default J = 4 moves mu by less
than 1e-4 of its value against J = 40 on the paper machine. At the base frequencies 0 and
pi / T two aliases are complex conjugates of each other; treating them as independent only
enlarges the set, so the bound holds there too. The lower bound beside it is
:mod:`cd_design.harmonic_worst`: a stable rational Delta built from the support points.
Times in seconds, frequencies in rad/s.
"""

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple, Union

from cd_core.lti import Lti
from cd_core.weights import LeadLagWeight, Weights
from cd_design.frequency_grid import Peak, refined_peaks, refinement_points
from cd_design.sampled import controller_responses, SampledPlant
import numpy as np

__all__ = ['DEFAULT_ALIASES', 'HarmonicTerms', 'harmonic_cap', 'harmonic_mu', 'harmonic_peaks',
           'harmonic_terms', 'worst_deltas']

#: Aliases taken exactly on each side of the base frequency (the rest: the tail bound).
DEFAULT_ALIASES = 4
#: Most steps of the support point onto the target (it converges in about 5).
_MAX_STEPS = 40
#: The 9 points of the arc search of :func:`_arc_maximum`, as fractions of the arc.
_ARC = np.linspace(0.0, 1.0, 9)


@dataclass(frozen=True, eq=False)
class HarmonicTerms:
    """
    The harmonic form of K sampled loops at P base frequencies (module docstring).

    Attributes
    ----------
    target : numpy.ndarray
        -(1 + k P) at the base frequencies, (K, P).
    u : numpy.ndarray
        k h_j p_j / T of the aliases |j| <= J, (K, P, 2 J + 1).
    w_i, w_o : numpy.ndarray
        |w_I|, |w_O| at the aliases, (K, P, 2 J + 1).
    tail : numpy.ndarray
        Bound of sum over |j| > J of |u_j|, (K, P).
    wbar_i, wbar_o : numpy.ndarray
        Largest |w_I|, |w_O| over the omitted aliases, (K, P).
    w_p : numpy.ndarray
        |w_P| at the base frequencies (zeros: robust stability), (K, P).
    sample_time_s : float
        T, seconds.

    """

    target: np.ndarray
    u: np.ndarray
    w_i: np.ndarray
    w_o: np.ndarray
    tail: np.ndarray
    wbar_i: np.ndarray
    wbar_o: np.ndarray
    w_p: np.ndarray
    sample_time_s: float


def _beyond(weight: LeadLagWeight, omega_rad_s: np.ndarray) -> np.ndarray:
    """Return max |w(j w)| over |w| >= omega (a first-order weight is monotone in |w|)."""
    return np.asarray(np.maximum(np.abs(weight(1j * omega_rad_s)), weight.hf_gain))


def _trigamma(x: np.ndarray) -> np.ndarray:
    """
    Return an upper bound of the trigamma function psi_1(x), x > 0, to 3e-13 relative.

    psi_1(x) = 1 / x^2 + psi_1(x + 1) moves every x by one count to at least 10, then the
    asymptotic series 1/y + 1/(2 y^2) + 1/(6 y^3) - 1/(30 y^5) + 1/(42 y^7) - 1/(30 y^9)
    + 5/(66 y^11): the series encloses psi_1 (each remainder has the sign of its first omitted
    term), and that term, -691/(2730 y^13), is negative, so the sum is above psi_1 and the tail
    bound holds.
    """
    x = np.asarray(x, dtype=float)
    shift = np.arange(max(int(np.ceil(10.0 - float(np.min(x, initial=10.0)))), 0))
    total = (1.0 / (x[..., None] + shift) ** 2).sum(axis=-1)
    y = x + shift.size  # every point moved by the same count: all at least 10
    inv = 1.0 / y
    inv2 = inv * inv
    series = inv * (1.0 + inv * (0.5 + inv * (1.0 / 6.0 + inv2 * (
        -1.0 / 30.0 + inv2 * (1.0 / 42.0 + inv2 * (-1.0 / 30.0 + inv2 * 5.0 / 66.0))))))
    return np.asarray(total + series)


def harmonic_terms(plant: SampledPlant, controllers: Sequence[Lti], weights: Weights,
                   omega_rad_s: np.ndarray, performance: Union[bool, Sequence[bool]] = True,
                   aliases: int = DEFAULT_ALIASES) -> HarmonicTerms:
    """
    Return the harmonic form of the loops of K controllers at base frequencies (K, P) rad/s.

    ``performance``: with w_P (robust performance) or without (stability), for all loops or one
    per loop. What does not depend on the controller (hold, plant and weights at the aliases,
    the tail's sum) is computed once per distinct frequency.
    """
    omega = np.asarray(omega_rad_s, dtype=float).reshape(len(controllers), -1)
    period, tau = plant.sample_time_s, plant.tau_s
    omega_s = 2.0 * np.pi / period
    distinct, where = np.unique(omega, return_inverse=True)
    where = where.reshape(omega.shape)
    s = 1j * (distinct[:, None] + np.arange(-aliases, aliases + 1) * omega_s)
    held = (1.0 - np.exp(-s * period)) / s * np.exp(-plant.theta_s * s) / (
        (tau * s + 1.0) * period)
    ratio = distinct / omega_s
    tail_sum = (_trigamma(aliases + 1 + ratio) + _trigamma(aliases + 1 - ratio)) / omega_s ** 2
    tail_unit = np.abs(1.0 - np.exp(-1j * distinct * period)) * tail_sum / (period * tau)
    first_omitted = (aliases + 1) * omega_s - distinct
    k = controller_responses(controllers, omega) * plant.estimator_response(omega)
    with_w_p = np.broadcast_to(np.asarray(performance, dtype=bool), (len(controllers),))
    w_p = np.where(with_w_p[:, None], np.abs(weights.w_p(1j * distinct))[where], 0.0)
    return HarmonicTerms(-(1.0 + k * plant.nominal_response(distinct)[where]),
                         k[..., None] * held[where], np.abs(weights.w_i(s))[where],
                         np.abs(weights.w_o(s))[where], np.abs(k) * tail_unit[where],
                         _beyond(weights.w_i, first_omitted)[where],
                         _beyond(weights.w_o, first_omitted)[where], w_p, period)


def _arc_maximum(gamma: np.ndarray, alpha: np.ndarray, beta: np.ndarray,
                 x: Optional[np.ndarray]) -> np.ndarray:
    """
    Return the x maximizing alpha cos x + beta |e^{j gamma} + alpha e^{j x}|.

    Both terms fall away from the short arc between 0 and gamma, so the maximum lies on it:
    the best of 9 points on the arc (or the warm start ``x``), then Newton steps.
    """
    steps = 3
    if x is None:
        arc = gamma[..., None] * _ARC
        a, g = alpha[..., None], gamma[..., None]
        values = a * np.cos(arc) + beta[..., None] * np.sqrt(1 + a * a + 2 * a * np.cos(arc - g))
        x = np.take_along_axis(arc, np.argmax(values, axis=-1)[..., None], -1)[..., 0]
        steps = 4
    low, high = np.minimum(gamma, 0.0), np.maximum(gamma, 0.0)
    x = np.minimum(np.maximum(x, low), high)
    cos_g, sin_g, one = np.cos(gamma), np.sin(gamma), 1.0 + alpha * alpha
    for _ in range(steps):
        cos_x, sin_x = np.cos(x), np.sin(x)
        c, sn = cos_x * cos_g + sin_x * sin_g, sin_x * cos_g - cos_x * sin_g  # of x - gamma
        inverse = 1.0 / np.sqrt(one + 2.0 * alpha * c)
        scaled = beta * alpha * inverse
        slope = -alpha * sin_x - scaled * sn
        curve = -alpha * cos_x - scaled * c - scaled * alpha * (sn * inverse) ** 2
        concave = curve < 0  # elsewhere no step (np.where: cheaper than a masked divide here)
        step = np.where(concave, slope / np.where(concave, curve, -1.0), 0.0)
        x = np.minimum(np.maximum(x - step, low), high)
    return x


def _support(terms: HarmonicTerms, rows: np.ndarray, phi: np.ndarray, r: np.ndarray,
             x: Optional[np.ndarray]) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Return H(phi, r), dH/dr, the support point and the arc angles at the points ``rows``.

    ``rows`` index the flattened (K, P) points; phi and r are per point.
    """
    n_alias = terms.u.shape[-1]
    u = terms.u.reshape(-1, n_alias)[rows]
    w_i, w_o = terms.w_i.reshape(-1, n_alias)[rows], terms.w_o.reshape(-1, n_alias)[rows]
    v = u * np.exp(-1j * phi)[:, None]
    gamma, size = np.angle(v), np.abs(v)
    alpha, beta = r[:, None] * w_i, r[:, None] * w_o
    x = _arc_maximum(gamma, alpha, beta, x)
    turn = np.exp(1j * (x - gamma))
    z1 = 1.0 + alpha * turn
    vz = v * z1
    size_vz = np.abs(vz)  # = |v| |e^{j gamma} + alpha e^{j x}|
    unit = np.divide(np.conj(vz), size_vz, out=np.ones_like(vz), where=size_vz > 0)
    z2 = 1.0 + beta * unit
    value = size * alpha * np.cos(x) + beta * size_vz
    slope = w_i * np.real(v * turn * z2) + w_o * size_vz
    point = (u * (z1 * z2 - 1.0)).sum(axis=1)
    tail = terms.tail.reshape(-1)[rows]
    wbi, wbo = terms.wbar_i.reshape(-1)[rows], terms.wbar_o.reshape(-1)[rows]
    w_p = terms.w_p.reshape(-1)[rows]
    disk = tail * (r * (wbi + wbo) + r * r * wbi * wbo) + r * w_p
    disk_slope = tail * (wbi + wbo + 2.0 * r * wbi * wbo) + w_p
    return (value.sum(axis=1) + disk, slope.sum(axis=1) + disk_slope,
            point + disk * np.exp(1j * phi), x)


def harmonic_cap(terms: HarmonicTerms) -> np.ndarray:
    """
    Return a cheap upper bound of :func:`harmonic_mu` (K, P): every summand in a disk at 0.

    The disk of u_j (D(1, a) D(1, b) - 1) has radius |u_j| (a + b + a b); the radius of the sum
    reaches |target| at the root of a quadratic in r.
    """
    size = np.abs(terms.u)
    quad = (size * terms.w_i * terms.w_o).sum(-1) + terms.tail * terms.wbar_i * terms.wbar_o
    lin = ((size * (terms.w_i + terms.w_o)).sum(-1) + terms.tail * (terms.wbar_i + terms.wbar_o)
           + terms.w_p)
    reach = np.abs(terms.target)
    r = 2.0 * reach / (lin + np.sqrt(lin * lin + 4.0 * quad * reach))
    with np.errstate(divide='ignore'):
        return np.asarray(1.0 / r)


def _mu_at(terms: HarmonicTerms, rows: np.ndarray,
           start: Optional[Tuple[np.ndarray, np.ndarray]] = None
           ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the upper bound of mu at the flattened points ``rows`` and the best direction phi.

    One support evaluation per step moves r by Newton's step onto the hyperplane of direction
    phi through the target and phi by the tangential miss over the curvature radius (about
    r dH/dr), that turn scaled by the secant through the last two (a miss that shrinks by a
    steady ratio is a turn short by that ratio); every (phi, r) whose support stays below the
    target's reach certifies mu <= 1 / r, and the largest such r counts. A point stops when
    both steps are at round-off. ``start``: phi and mu per point to start from (a neighbouring
    frequency's; a non-finite entry starts cold, from the direction of the target and the
    disk cap): the directions of a separating line form one arc, so the iteration reaches the
    same best direction from any start.
    """
    target = terms.target.reshape(-1)[rows]
    r = 1.0 / harmonic_cap(terms).reshape(-1)[rows]  # r(phi) >= this at phi = arg(target)
    phi = np.angle(target)
    if start is not None:
        warm = np.isfinite(start[0]) & np.isfinite(start[1]) & (start[1] > 0)
        phi = np.where(warm, start[0], phi)
        r = np.where(warm, 1.0 / np.where(warm, start[1], 1.0), r)
    best, best_phi = np.zeros(rows.size), phi.copy()
    active = np.arange(rows.size)
    x: Optional[np.ndarray] = None
    last_turn, last_step = np.zeros(rows.size), np.zeros(rows.size)
    for _ in range(_MAX_STEPS):
        h, slope, point, x = _support(terms, rows[active], phi, r, x)
        reach = np.real(np.exp(-1j * phi) * target[active])
        slope = np.maximum(slope, 1e-300)
        # Below the reach r <= r(phi); just above, its first-order correction is (to round-off).
        safe = r - np.maximum(h - reach, 0.0) / slope
        better = safe > best[active]
        best[active[better]], best_phi[active[better]] = safe[better], phi[better]
        step = (reach - h) / slope
        turn = np.imag(np.exp(-1j * phi) * (target[active] - point)) / (r * slope)
        done = (np.abs(step) <= 1e-10 * r) & (np.abs(turn) <= 1e-6)
        keep = ~done
        active, x = active[keep], x[keep]
        turn, step, r, phi = turn[keep], step[keep], r[keep], phi[keep]
        # The secant gain: the last turn over the miss it removed (1 for a plain turn).
        removed = last_turn[keep] - turn
        gain = np.divide(last_step[keep], removed, out=np.ones_like(turn),
                         where=np.abs(removed) > 0)
        gain = np.where((gain > 0.5) & (gain < 8.0), gain, 1.0)
        last_step = np.clip(gain * turn, -0.5, 0.5)
        last_turn = turn
        r = np.maximum(r + step, 0.5 * r)
        phi = phi + last_step
        if active.size == 0:
            break
    with np.errstate(divide='ignore'):
        return np.asarray(1.0 / best), best_phi


def harmonic_mu(terms: HarmonicTerms, mask: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return the upper bound of the exact sampled-data mu (K, P); -inf outside ``mask``.

    Robust performance when the terms carry w_P, robust stability when not.
    """
    out = np.full(terms.target.shape, -np.inf)
    rows = np.flatnonzero(np.ones(out.shape, dtype=bool) if mask is None else mask)
    if rows.size:
        out.flat[rows] = _mu_at(terms, rows)[0]
    return out


def worst_deltas(terms: HarmonicTerms, weights: Weights, omega_rad_s: np.ndarray
                 ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return 1 / mu and the support point's Delta_I, Delta_O at the aliases of every point.

    ``omega_rad_s``: the base frequencies of ``terms`` (K, P). The values (K, P, 2 J + 1) have
    modulus 1 / mu: at the best direction they are the extreme points of the hulls whose sum
    reaches the target, the perturbation that a stable Delta interpolating them would need
    (:mod:`cd_design.harmonic_worst`).
    """
    rows = np.arange(terms.target.size)
    mu, phi = _mu_at(terms, rows)
    r = 1.0 / mu
    x = _support(terms, rows, phi, r, None)[3]
    n_alias = terms.u.shape[-1]
    v = terms.u.reshape(-1, n_alias) * np.exp(-1j * phi)[:, None]
    gamma = np.angle(v)
    alias = np.asarray(omega_rad_s, dtype=float).reshape(-1)[:, None] + (
        np.arange(n_alias) - n_alias // 2) * (2.0 * np.pi / terms.sample_time_s)
    w_i, w_o = weights.w_i(1j * alias), weights.w_o(1j * alias)
    z1 = 1.0 + r[:, None] * np.abs(w_i) * np.exp(1j * (x - gamma))
    delta_i = r[:, None] * np.exp(1j * (x - gamma - np.angle(w_i)))
    delta_o = r[:, None] * np.exp(-1j * (np.angle(v * z1) + np.angle(w_o)))
    shape = terms.target.shape + (n_alias,)
    return r.reshape(terms.target.shape), delta_i.reshape(shape), delta_o.reshape(shape)


def _joined(first: HarmonicTerms, second: HarmonicTerms) -> HarmonicTerms:
    """Return the terms of both sets of base frequencies, side by side (K, P1 + P2)."""
    arrays = {name: np.concatenate([getattr(first, name), getattr(second, name)], axis=1)
              for name in ('target', 'u', 'w_i', 'w_o', 'tail', 'wbar_i', 'wbar_o', 'w_p')}
    return HarmonicTerms(sample_time_s=first.sample_time_s, **arrays)


def harmonic_peaks(plant: SampledPlant, controllers: Sequence[Lti], weights: Weights,
                   omega_rad_s: np.ndarray, performance: Union[bool, Sequence[bool]],
                   aliases: int = DEFAULT_ALIASES) -> List[Peak]:
    """
    Return the refined peaks over ``omega_rad_s`` (N,) of the exact bound of K loops.

    The cheap disk cap (:func:`harmonic_cap`) rules frequencies out: the bound is computed
    only where the cap still reaches the largest bound found on the loop's curve, so each
    curve's grid maximum is that of the whole curve; then :func:`refined_peaks`. Each round of
    grid points also computes the first refinement points around the curve's best point so far
    (the largest cap at first), so the refinement rarely needs a round of its own; its last
    point starts from the nearest first one. ``performance``: robust performance or stability,
    for all loops or one per loop.
    """
    omega = np.asarray(omega_rad_s, dtype=float)
    n_loops, n = len(controllers), omega.size
    loops = np.arange(n_loops)
    terms = harmonic_terms(plant, controllers, weights, np.broadcast_to(omega, (n_loops, n)),
                           performance, aliases)
    cap = harmonic_cap(terms)
    values = np.full(cap.shape, -np.inf)
    best = np.argmax(cap, axis=1)
    todo = cap >= cap.max(axis=1, keepdims=True) * (1.0 - 1e-3)
    todo[loops, best] = True
    stage_at = np.full(n_loops, -1)
    stage = refinement_points(omega, best)  # log omega (K, Z)
    stage_mu, stage_phi = np.full(stage.shape, np.nan), np.full(stage.shape, np.nan)
    while True:
        move = stage_at != best
        if not (np.any(todo) or np.any(move)):
            break
        stage = np.where(move[:, None], refinement_points(omega, best), stage)
        both = _joined(terms, harmonic_terms(plant, controllers, weights, np.exp(stage),
                                             performance, aliases))
        mask = np.concatenate([todo, np.broadcast_to(move[:, None], stage.shape)], axis=1)
        rows = np.flatnonzero(mask)
        found, phi = np.full(mask.shape, np.nan), np.full(mask.shape, np.nan)
        found.flat[rows], phi.flat[rows] = _mu_at(both, rows)
        values[todo] = found[:, :n][todo]
        stage_mu[move], stage_phi[move], stage_at[move] = found[move, n:], phi[move, n:], \
            best[move]
        todo = ~np.isfinite(values) & (cap >= values.max(axis=1, keepdims=True))
        best = np.argmax(values, axis=1)

    def at(w: np.ndarray) -> np.ndarray:
        w = np.asarray(w, dtype=float)
        near = np.argmin(np.abs(np.log(w)[:, :, None] - stage[:, None, :]), axis=-1)
        start = (np.take_along_axis(stage_phi, near, 1).ravel(),
                 np.take_along_axis(stage_mu, near, 1).ravel())
        found = harmonic_terms(plant, controllers, weights, w, performance, aliases)
        return _mu_at(found, np.arange(w.size), start)[0].reshape(w.shape)

    return refined_peaks(values, omega, at, (stage_at, stage_mu))
