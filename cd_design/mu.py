"""
The per-mode closed loop M_i(j omega) and its structured singular value, seed eq. (10), (45)-(50).

For one singular mode i (plant sigma_i p(s), controller k_i(s), L = sigma_i p k_i, S = 1/(1 + L),
T = L S) the closed loop seen by diag(delta_I, delta_O, delta_P) is (``paper_machine_model.md``;
the seed's eq. 50 is unreadable)::

    M_i = [[ -w_I T,          -w_I k_i S,   w_I k_i S ],
           [  w_O sigma_i p S, -w_O T,       w_O T     ],
           [  w_P sigma_i p S,  w_P S,      -w_P S     ]]

Three complex scalar blocks: mu equals its D-scaled upper bound (eq. 10; 2S + F <= 3), so
``mu_upper_bound`` *is* mu. It minimizes sigma_max(D M D^-1) over D = diag(d1, d2, 1), d > 0,
for every frequency at once. With A = D M D^-1 the eigenvalues of A^H A are the roots of
lambda^3 - c1 lambda^2 + c2 lambda - c3, where c1 = ||A||_F^2 and c2 (the sum of the squared
2 x 2 minors of A) are sums of exponentials of x = log d and c3 = |det M|^2 does not depend on D.
So the largest root lambda_max = sigma_max^2 (convex in x), its gradient and its Hessian are
explicit, and a vectorized damped Newton iteration (started from the Frobenius-optimal,
Osborne-like scaling, or from a warm start) converges in a few steps at a few microseconds per
frequency. Frequencies where the top two singular values meet at the optimum (a non-smooth point;
non-generic for complex M) are finished by a nested golden-section search. So are those where a
Newton step failed (a non-finite step, an ascent direction, or no decrease along it while the
Newton decrement is still above round-off): that is no convergence, and it is flagged
(``MuUpperBound.newton_failed`` and a RuntimeWarning), never counted as converged. The
robust-stability mu of the top-left 2 x 2 block has the closed form
mu^2 = (F + sqrt(F^2 - 4 |det|^2)) / 2, F = |m11|^2 + |m22|^2 + 2 |m12 m21|.

Along a frequency curve the D-scales vary smoothly: :func:`curve_start` solves every 16th
frequency and interpolates a warm start for the rest, and :func:`grid_maximum` finds a curve's
largest mu iterating only the frequencies whose upper bound at the warm start (any D bounds mu)
still reaches it. The lower bound max over unit-modulus diagonal Q of rho(Q M) (eq. 10), a check
of this one, is :func:`cd_design.mu_lower.mu_lower_bound`.
"""

from dataclasses import dataclass
from typing import Callable, Optional, Tuple
import warnings

from cd_core.weights import Weights
from cd_design.golden import golden_section
from cd_design.sigma3 import char_coefficients, invariants, largest_root
import numpy as np
from numpy.typing import ArrayLike

__all__ = ['MuCurve', 'MuUpperBound', 'closed_loop_from_responses', 'curve_start',
           'default_frequency_grid', 'fopdt_response', 'grid_maximum', 'mode_closed_loop',
           'mu_curve', 'mu_upper_bound', 'robust_stability_mu', 'rs_mu_curve']

_X_MAX = 23.0  # bound on |log d|: d in [1e-10, 1e10]
#: Newton steps of the knots of :func:`curve_start` (most converge in 8).
_START_STEPS = 8
#: A line search that finds no decrease is round-off (converged) when the Newton decrement
#: -g.step ~ 2 (f - f*) is below this fraction of f; above, the step failed.
_ROUND_OFF_DECREMENT = 1e-9


def default_frequency_grid(n_points: int = 400, low_rad_per_min: float = 1e-4,
                           high_rad_per_min: float = 1e2) -> np.ndarray:
    """Return ``n_points`` log-spaced frequencies in rad/s covering the given rad/min range."""
    if n_points < 2 or not 0 < low_rad_per_min < high_rad_per_min:
        raise ValueError('need n_points >= 2 and 0 < low_rad_per_min < high_rad_per_min')
    return np.logspace(np.log10(low_rad_per_min), np.log10(high_rad_per_min), n_points) / 60.0


def closed_loop_from_responses(p: ArrayLike, k: ArrayLike, sigma: ArrayLike, w_i: ArrayLike,
                               w_o: ArrayLike, w_p: ArrayLike) -> np.ndarray:
    """
    Return M_i of the module docstring from frequency responses, shape (..., 3, 3).

    Parameters
    ----------
    p, k : array_like
        p(j omega) (unit-gain dynamics, eq. 28) and the SISO controller k_i(j omega).
    sigma : array_like
        The mode's singular value sigma_i (broadcast against the responses).
    w_i, w_o, w_p : array_like
        The weights at the same frequencies, eq. (46)-(47).

    """
    p, k, sigma, w_i, w_o, w_p = (np.asarray(a, dtype=complex)
                                  for a in (p, k, sigma, w_i, w_o, w_p))
    gp = sigma * p
    sens = 1.0 / (1.0 + gp * k)
    comp, ks, gs = gp * k * sens, k * sens, gp * sens
    # Broadcast by the assignments (no full-size copies of the weights).
    m = np.empty(np.broadcast_shapes(gp.shape, k.shape, w_i.shape, w_o.shape, w_p.shape)
                 + (3, 3), dtype=complex)
    m[..., 0, 0], m[..., 0, 1] = -w_i * comp, -w_i * ks
    m[..., 1, 0], m[..., 1, 1] = w_o * gs, -w_o * comp
    m[..., 2, 0], m[..., 2, 1] = w_p * gs, w_p * sens
    m[..., 2] = -m[..., 1]  # the third column is minus the second
    return m


def fopdt_response(theta_s: float, tau_s: float, s: np.ndarray) -> np.ndarray:
    """Return p(s) = exp(-theta s)/(tau s + 1) of eq. (28) at complex s (rad/s); theta, tau: s."""
    s = np.asarray(s, dtype=complex)
    return np.exp(-theta_s * s) / (tau_s * s + 1.0)


def mode_closed_loop(omega_rad_s: np.ndarray, controller_response: np.ndarray, sigma: ArrayLike,
                     theta_s: float, tau_s: float, weights: Weights) -> np.ndarray:
    """
    Return M_i(j omega), shape (N, 3, 3), for any SISO controller k_i(j omega) of shape (N,).

    PI, PID or any other controller (e.g. a state-space H-infinity one) given by its frequency
    response at ``omega_rad_s`` (rad/s); p(s) = exp(-theta s)/(tau s + 1) of eq. (28) with
    theta, tau in seconds; ``weights`` of eq. (46)-(48).
    """
    s = 1j * np.asarray(omega_rad_s, dtype=float)
    return closed_loop_from_responses(fopdt_response(theta_s, tau_s, s), controller_response,
                                      sigma, *weights.evaluate(s))


@dataclass(frozen=True, eq=False)
class MuUpperBound:
    """
    The D-scaled upper bound of eq. (10) at each of N matrices.

    Attributes
    ----------
    mu : numpy.ndarray
        sigma_max(D M D^-1) at the optimal D, shape (N,); equal to mu for <= 3 scalar blocks.
    d_scales : numpy.ndarray
        The optimal D = diag(d_1, ..., d_b) with d_b = 1, shape (N, b).
    refined : numpy.ndarray
        Where the Newton iteration was finished by the golden-section search, shape (N,).
    newton_failed : numpy.ndarray
        Where a Newton step failed (non-finite, or no decrease above round-off), shape (N,);
        those matrices are among ``refined`` and a RuntimeWarning says how many.

    """

    mu: np.ndarray
    d_scales: np.ndarray
    refined: np.ndarray
    newton_failed: np.ndarray


def _lambda_max(x: np.ndarray, a1: np.ndarray, a2: np.ndarray, c3: np.ndarray) -> np.ndarray:
    c1, c2 = char_coefficients(x, a1, a2, derivatives=False)
    return largest_root(c1, c2, c3)


def _newton_direction(grad: np.ndarray, hess: np.ndarray) -> np.ndarray:
    """Return -H^-1 g for stacked 2 x 2 Hessians, shifted to be positive definite."""
    a, b, d = hess[:, 0, 0], 0.5 * (hess[:, 0, 1] + hess[:, 1, 0]), hess[:, 1, 1]
    mid, rad = 0.5 * (a + d), np.sqrt((0.5 * (a - d)) ** 2 + b * b)
    low, scale = mid - rad, np.maximum(np.abs(mid) + rad, 1e-300)
    shift = np.where(low < 1e-10 * scale, 1e-10 * scale - low, 0.0)
    a, d = a + shift, d + shift
    det = a * d - b * b
    step = -np.stack([d * grad[:, 0] - b * grad[:, 1], a * grad[:, 1] - b * grad[:, 0]], axis=1)
    step /= det[:, None]
    big = np.abs(step).max(axis=1, keepdims=True)
    return np.asarray(step * np.minimum(1.0, 4.0 / np.maximum(big, 1e-300)))


def _objective(x: np.ndarray, a1: np.ndarray, a2: np.ndarray, c3: np.ndarray,
               frobenius: bool) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return c1 or lambda_max with gradient and Hessian in x (implicit root derivatives)."""
    c1, c2, g1, g2, h1, h2 = char_coefficients(x, a1, a2, derivatives=True)
    if frobenius:
        return c1, g1, h1
    f = largest_root(c1, c2, c3)
    # P(l) = l^3 - c1 l^2 + c2 l - c3 = 0: dl/dc1 = l^2 / P', dl/dc2 = -l / P', and the
    # second derivatives from differentiating P'(l) dl/dc_a + dP/dc_a = 0 once more.
    pl = np.maximum((3.0 * f - 2.0 * c1) * f + c2, 1e-300)
    l1, l2, pll = f * f / pl, -f / pl, 6.0 * f - 2.0 * c1
    l11 = -(pll * l1 * l1 - 4.0 * f * l1) / pl
    l22 = -(pll * l2 * l2 + 2.0 * l2) / pl
    l12 = -(pll * l1 * l2 + l1 - 2.0 * f * l2) / pl
    grad = l1[:, None] * g1 + l2[:, None] * g2
    g11, g22 = np.einsum('ni,nj->nij', g1, g1), np.einsum('ni,nj->nij', g2, g2)
    g12 = np.einsum('ni,nj->nij', g1, g2)
    hess = (l1[:, None, None] * h1 + l2[:, None, None] * h2 + l11[:, None, None] * g11
            + l12[:, None, None] * (g12 + g12.transpose(0, 2, 1)) + l22[:, None, None] * g22)
    return f, grad, hess


def _newton(x: np.ndarray, a1: np.ndarray, a2: np.ndarray, c3: np.ndarray, frobenius: bool,
            max_iter: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Damped Newton on c1 (frobenius) or on lambda_max; return x, converged and failed masks.

    A row stops when converged, or failed: a non-finite step, a step that is not a descent
    direction, or a line search without decrease while the Newton decrement is above round-off
    (:data:`_ROUND_OFF_DECREMENT`). The full step is tried with the objective's derivatives, so
    when it is accepted (near the optimum, always) it is the next iteration's objective.
    """
    done = np.zeros(x.shape[0], dtype=bool)
    failed = np.zeros(x.shape[0], dtype=bool)
    active = np.arange(x.shape[0])
    with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
        f, grad, hess = _objective(x, a1, a2, c3, frobenius)
    for _ in range(max_iter):
        if active.size == 0:
            break
        with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
            step = _newton_direction(grad, hess)
            slope = np.einsum('ni,ni->n', grad, step)
        tiny = np.abs(step).max(axis=1) < 1e-12
        # A failed step: non-finite, or not a descent direction (H is shifted positive definite,
        # so only a wrong gradient or Hessian gives one).
        bad = ~np.all(np.isfinite(step), axis=1) | ~np.isfinite(slope)
        bad |= (slope > 1e-12 * f) & ~tiny
        # Newton decrement -g.step ~ 2 (f - f*): below 1e-12 f the bound is exact to ~1e-12.
        converged = ~bad & ((-slope <= 1e-12 * f) | tiny)
        done[active[converged]] = True
        failed[active[bad]] = True
        keep = ~(converged | bad)
        active, f, step, slope = active[keep], f[keep], step[keep], slope[keep]
        if active.size == 0:
            break
        trial = np.clip(x[active] + step, -_X_MAX, _X_MAX)
        with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
            f_new, grad, hess = _objective(trial, a1[active], a2[active], c3[active], frobenius)
        ok = f_new <= f + 1e-4 * slope + 1e-15 * f
        x[active[ok]] = trial[ok]
        pending, t = np.flatnonzero(~ok), np.full(int(np.count_nonzero(~ok)), 0.5)
        moved = []
        for _ in range(39):
            if pending.size == 0:
                break
            rows = active[pending]
            trial = np.clip(x[rows] + t[:, None] * step[pending], -_X_MAX, _X_MAX)
            if frobenius:
                value = char_coefficients(trial, a1[rows], a2[rows], False)[0]
            else:
                value = _lambda_max(trial, a1[rows], a2[rows], c3[rows])
            down = value <= f[pending] + 1e-4 * t * slope[pending] + 1e-15 * f[pending]
            x[rows[down]] = trial[down]
            moved.append(pending[down])
            pending, t = pending[~down], t[~down] * 0.5
        # No decrease along a descent direction: round-off if the decrement is tiny, else a
        # failed step (not converged: the caller refines and flags it).
        round_off = -slope[pending] <= _ROUND_OFF_DECREMENT * f[pending]
        done[active[pending[round_off]]] = True
        failed[active[pending[~round_off]]] = True
        if moved and np.concatenate(moved).size:
            back = np.concatenate(moved)
            rows = active[back]
            with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
                f_new[back], grad[back], hess[back] = _objective(x[rows], a1[rows], a2[rows],
                                                                 c3[rows], frobenius)
        going = np.ones(active.size, dtype=bool)
        going[pending] = False
        active, f, grad, hess = active[going], f_new[going], grad[going], hess[going]
    return x, done, failed


def _sigma_max(m: np.ndarray, x: np.ndarray) -> np.ndarray:
    d = np.exp(np.concatenate([x, np.zeros(x.shape[:-1] + (1,))], axis=-1))
    return np.linalg.svd(m * d[..., :, None] / d[..., None, :], compute_uv=False)[..., 0]


def _refine_nonsmooth(a1: np.ndarray, a2: np.ndarray, c3: np.ndarray, x: np.ndarray,
                      half_width: float = 3.0) -> np.ndarray:
    """Minimize lambda_max (convex in x) by nested golden sections in a box around x."""
    def inner(x0: np.ndarray, rows: np.ndarray) -> np.ndarray:
        def f(x1: np.ndarray) -> np.ndarray:
            return _lambda_max(np.stack([x0, x1], axis=1), a1[rows], a2[rows], c3[rows])
        return golden_section(f, x[rows, 1] - half_width, x[rows, 1] + half_width, 40).mid

    n = x.shape[0]

    def outer(x0: np.ndarray) -> np.ndarray:
        rows = np.arange(n)
        return _lambda_max(np.stack([x0, inner(x0, rows)], axis=1), a1, a2, c3)

    x0 = golden_section(outer, x[:, 0] - half_width, x[:, 0] + half_width, 40).mid
    return np.asarray(np.clip(np.stack([x0, inner(x0, np.arange(n))], axis=1), -_X_MAX, _X_MAX))


def _upper_bound_3x3(m: np.ndarray, log_d0: Optional[np.ndarray]
                     ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return log D, the refined mask and the Newton-failure mask (module docstring)."""
    n = m.shape[0]
    a1, a2, c3 = invariants(m)
    if log_d0 is None:  # only a starting point: a failure here costs iterations, not accuracy
        x = _newton(np.zeros((n, 2)), a1, a2, c3, frobenius=True, max_iter=30)[0]
    else:
        x = np.clip(np.array(log_d0, dtype=float).reshape(n, 2), -_X_MAX, _X_MAX)
    x, done, failed = _newton(x, a1, a2, c3, frobenius=False, max_iter=60)
    c1, c2 = char_coefficients(x, a1, a2, derivatives=False)
    lam = largest_root(c1, c2, c3)
    # (lambda_1 - lambda_2)(lambda_1 - lambda_3) / lambda_1^2: near 0 the top two singular
    # values meet and lambda_max may be non-smooth at the optimum (only for special M).
    gap = ((3.0 * lam - 2.0 * c1) * lam + c2) / np.maximum(lam * lam, 1e-300)
    refined = (~done | failed | (gap < 1e-6)) & (lam > 0)
    if np.any(refined):
        idx = np.flatnonzero(refined)
        better = _refine_nonsmooth(a1[idx], a2[idx], c3[idx], x[idx])
        keep = _sigma_max(m[idx], better) < _sigma_max(m[idx], x[idx])
        x[idx[keep]] = better[keep]
    failed &= lam > 0  # M = 0: nothing to scale
    if np.any(failed):
        warnings.warn(f'mu_upper_bound: a Newton step on the D-scales failed at '
                      f'{int(np.count_nonzero(failed))} of {n} matrices (non-finite, ascent, or '
                      'no decrease above round-off); finished there by the golden-section search '
                      '(MuUpperBound.newton_failed)', RuntimeWarning, stacklevel=3)
    return x, refined, failed


def _rank_one_start(m: np.ndarray) -> np.ndarray:
    """
    Return log(d1, d2) optimal for the rank-one part u1 s1 v1^H of M (N, 3, 3).

    sigma_max(D u v^H D^-1) = ||D u|| ||D^-1 v|| is least at d_j^2 = |v_j| / |u_j|.
    """
    u, _, vh = np.linalg.svd(m)
    with np.errstate(divide='ignore'):
        half = 0.5 * (np.log(np.abs(vh[:, 0, :])) - np.log(np.abs(u[:, :, 0])))
    x = np.nan_to_num(half[:, :2] - half[:, 2:], nan=0.0, posinf=_X_MAX, neginf=-_X_MAX)
    return np.asarray(np.clip(x, -_X_MAX, _X_MAX))


def curve_start(m: np.ndarray, stride: int = 16) -> np.ndarray:
    """
    Return a warm start log(d1, d2) (..., N, 2) for matrices M (..., N, 3, 3) along a curve.

    The optimal D-scales vary smoothly along a frequency curve: every ``stride``-th matrix (and
    the last) takes a few Newton steps from the scaling of its rank-one part, the others start
    from the linear interpolation between them. Only a starting point: it changes the
    iterations, not the bound.
    """
    m = np.asarray(m, dtype=complex)
    n = m.shape[-3]
    lead = m.shape[:-3]
    flat = m.reshape((-1, n, 3, 3))
    knots = np.unique(np.r_[np.arange(0, n, max(int(stride), 1)), n - 1])
    sub = flat[:, knots].reshape(-1, 3, 3)
    scale = np.abs(sub).max(axis=(1, 2))
    sub = sub / np.where(scale > 0, scale, 1.0)[:, None, None]
    # A start needs no convergence to round-off: a few Newton steps, no non-smooth finish.
    x_knots = _newton(_rank_one_start(sub), *invariants(sub), frobenius=False,
                      max_iter=_START_STEPS)[0].reshape(flat.shape[0], knots.size, 2)
    index = np.arange(n)
    x = np.stack([np.stack([np.interp(index, knots, row[:, k]) for k in range(2)], axis=-1)
                  for row in x_knots])
    return np.asarray(x.reshape(lead + (n, 2)))


def grid_maximum(m: np.ndarray, log_d0: np.ndarray,
                 extra: Optional[Callable[[np.ndarray], Tuple[np.ndarray, np.ndarray]]] = None
                 ) -> Tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
    """
    Return mu_upper_bound(m, log_d0).mu where it can be a curve's largest (-inf elsewhere).

    Any D gives an upper bound sigma_max(D M D^-1) >= mu (eq. 10), so the bound at the warm
    start D0 (from the invariants, one cubic per matrix) caps every matrix: those whose cap is
    below the largest mu computed on their curve cannot hold its maximum and are not iterated.
    The others (the top caps first, then every cap still reaching the maximum found) get the
    D-iteration of :func:`mu_upper_bound`, so each curve's maximum and its index are exactly
    those of the full curve.

    Parameters
    ----------
    m : array_like
        Curves of matrices (K, N, 3, 3) with three complex scalar blocks.
    log_d0 : array_like
        Warm start log(d1, d2), shape (K, N, 2) (:func:`curve_start`, or a neighbouring
        lambda's).
    extra : callable, optional
        Maps each curve's index of the largest cap (K,) to more matrices (R, 3, 3) and their
        warm starts (R, 2), iterated with the first candidates (e.g. the points a refinement
        around the likely maximum needs: one iteration instead of two).

    Returns
    -------
    values : numpy.ndarray
        mu where computed, -inf where it is certified below its curve's maximum, (K, N).
    log_d : numpy.ndarray
        The optimal log D where computed, ``log_d0`` elsewhere, shape (K, N, 2).
    extra_mu : numpy.ndarray or None
        mu of the ``extra`` matrices (R,).

    """
    curves = np.asarray(m, dtype=complex)
    flat = curves.reshape(-1, 3, 3)
    x = np.clip(np.array(log_d0, dtype=float).reshape(-1, 2), -_X_MAX, _X_MAX)
    scale = np.abs(flat).max(axis=(1, 2))
    norm = flat / np.where(scale > 0, scale, 1.0)[:, None, None]
    a1, a2, c3 = invariants(norm)
    with np.errstate(over='ignore', invalid='ignore'):
        cap = np.sqrt(np.maximum(_lambda_max(x, a1, a2, c3), 0.0)) * scale
    cap = np.where(np.isfinite(cap), cap, np.inf).reshape(curves.shape[:2])
    values = np.full(cap.shape, -np.inf)
    todo = cap >= (1.0 - 1e-3) * cap.max(axis=1, keepdims=True)
    extra_mu = None
    if extra is not None:
        more, more_x = extra(np.argmax(cap, axis=1))
        more = np.asarray(more, dtype=complex).reshape(-1, 3, 3)
        idx = np.flatnonzero(todo)
        bound = mu_upper_bound(np.concatenate([flat[idx], more]),
                               np.concatenate([x[idx], np.asarray(more_x).reshape(-1, 2)]))
        x[idx] = np.log(bound.d_scales[:idx.size, :2])
        values.flat[idx] = bound.mu[:idx.size]
        extra_mu = bound.mu[idx.size:]
        todo = ~np.isfinite(values) & (cap >= (1.0 - 1e-9) * values.max(axis=1, keepdims=True))
    while np.any(todo):
        idx = np.flatnonzero(todo)
        x[idx] = _upper_bound_3x3(norm[idx], x[idx])[0]
        values.flat[idx] = _sigma_max(flat[idx], x[idx])
        # The cubic's round-off is far below this margin, so no maximum is pruned.
        todo = ~np.isfinite(values) & (cap >= (1.0 - 1e-9) * values.max(axis=1, keepdims=True))
    return values, x.reshape(curves.shape[:2] + (2,)), extra_mu


def mu_upper_bound(m: np.ndarray, log_d0: Optional[np.ndarray] = None) -> MuUpperBound:
    """
    Return min over D of sigma_max(D M D^-1) for 1, 2 or 3 complex scalar blocks, eq. (10).

    Parameters
    ----------
    m : array_like
        Matrices of shape (..., b, b), b in {1, 2, 3}, one complex scalar block per row.
    log_d0 : array_like, optional
        Warm start log(d_1..d_{b-1}), shape (..., b - 1) (e.g. from the neighbouring lambda).

    Returns
    -------
    MuUpperBound
        mu (...,), d_scales (..., b), refined (...,), newton_failed (...,). For b <= 3 the
        bound equals mu.

    """
    m = np.asarray(m, dtype=complex)
    if m.ndim < 2 or m.shape[-1] != m.shape[-2] or m.shape[-1] not in (1, 2, 3):
        raise ValueError(f'mu_upper_bound needs (..., b, b) matrices with b <= 3, got {m.shape}')
    lead, b = m.shape[:-2], m.shape[-1]
    flat = m.reshape((-1, b, b))
    refined = np.zeros(flat.shape[0], dtype=bool)  # b <= 2: closed forms, no iteration
    failed = np.zeros(flat.shape[0], dtype=bool)
    if b == 1:
        mu, x = np.abs(flat[:, 0, 0]), np.zeros((flat.shape[0], 0))
    elif b == 2:
        mu, x = _mu_2x2(flat)
    else:
        scale = np.abs(flat).max(axis=(1, 2))
        safe = np.where(scale > 0, scale, 1.0)
        warm = None if log_d0 is None else np.asarray(log_d0).reshape(-1, 2)
        x, refined, failed = _upper_bound_3x3(flat / safe[:, None, None], warm)
        mu = _sigma_max(flat, x)
    d = np.exp(np.concatenate([x, np.zeros((flat.shape[0], 1))], axis=1))
    return MuUpperBound(mu=mu.reshape(lead), d_scales=d.reshape(lead + (b,)),
                        refined=refined.reshape(lead), newton_failed=failed.reshape(lead))


def _mu_2x2(m: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Closed-form mu (and log d_1) of 2 x 2 matrices with two complex scalar blocks."""
    a11, a12, a21, a22 = (np.abs(m[:, i, j]) for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)))
    frob = a11 ** 2 + a22 ** 2 + 2.0 * a12 * a21
    det2 = np.abs(m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]) ** 2
    mu = np.sqrt(0.5 * (frob + np.sqrt(np.maximum(frob * frob - 4.0 * det2, 0.0))))
    with np.errstate(divide='ignore'):
        x = 0.5 * (np.log(a21) - np.log(a12))
    x = np.clip(np.nan_to_num(x, nan=0.0, posinf=_X_MAX, neginf=-_X_MAX), -_X_MAX, _X_MAX)
    return mu, x[:, None]


def robust_stability_mu(m: np.ndarray) -> np.ndarray:
    """Return mu of the top-left 2 x 2 block (delta_I, delta_O: robust stability), closed form."""
    m = np.asarray(m, dtype=complex)
    block = m[..., :2, :2]
    return np.asarray(_mu_2x2(block.reshape((-1, 2, 2)))[0].reshape(block.shape[:-2]))


@dataclass(frozen=True, eq=False)
class MuCurve:
    """
    mu over a frequency grid and its peak.

    Attributes
    ----------
    omega_rad_s : numpy.ndarray
        Frequencies, rad/s, shape (N,).
    mu : numpy.ndarray
        mu(j omega), shape (N,).
    d_scales : numpy.ndarray
        Optimal D-scales, shape (N, b), last column 1.
    peak : float
        max over the grid of mu.
    peak_omega_rad_s : float
        Where the peak is.

    """

    omega_rad_s: np.ndarray
    mu: np.ndarray
    d_scales: np.ndarray
    peak: float
    peak_omega_rad_s: float


def mu_curve(omega_rad_s: np.ndarray, m: np.ndarray,
             log_d0: Optional[np.ndarray] = None) -> MuCurve:
    """Return the robust-performance mu curve of M (N, 3, 3) over ``omega_rad_s``."""
    if log_d0 is None and np.shape(m)[-1] == 3:
        log_d0 = curve_start(m)
    bound = mu_upper_bound(m, log_d0)
    i = int(np.argmax(bound.mu))
    return MuCurve(np.asarray(omega_rad_s, float), bound.mu, bound.d_scales,
                   float(bound.mu[i]), float(omega_rad_s[i]))


def rs_mu_curve(omega_rad_s: np.ndarray, m: np.ndarray) -> MuCurve:
    """Return the robust-stability mu curve (top-left 2 x 2 block) of M over ``omega_rad_s``."""
    bound = mu_upper_bound(np.asarray(m)[..., :2, :2])
    i = int(np.argmax(bound.mu))
    return MuCurve(np.asarray(omega_rad_s, float), bound.mu, bound.d_scales,
                   float(bound.mu[i]), float(omega_rad_s[i]))
