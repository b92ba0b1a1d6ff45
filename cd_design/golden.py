"""
One-dimensional searches that evaluate many points per call.

- :func:`golden_section`: many independent unimodal minimizations at once (the non-smooth
  refinement of the D-scales, :mod:`cd_design.mu`, and the per-point IMC lambda of the
  full-block scale table, :mod:`cd_design.full_block_scales`). Each bracket [lo, hi] shrinks by
  0.618 per iteration, one function evaluation (vectorized over all brackets) each.
- :func:`batched_minimum` and :func:`bracketed_root`: one minimization or one root of a
  function whose cost is nearly that of one point for a few points at once (a lambda search:
  the mu peaks of several lambdas are one vectorized evaluation). Each round evaluates a few
  points around an interpolated estimate (the vertex of a parabola, the root of an inverse
  interpolation), spread by the estimate's own uncertainty, and keeps the bracket, so it ends
  within ``xtol`` of a unimodal minimum or a simple root in a few rounds where a sequential
  Brent search needs one evaluation per step.
"""

from typing import Callable, List, NamedTuple, Tuple

import numpy as np

__all__ = ['GoldenBracket', 'batched_minimum', 'bracketed_root', 'golden_section']

#: The most rounds of :func:`batched_minimum` and :func:`bracketed_root` (each at least halves
#: its bracket, so this is far beyond any tolerance).
_MAX_ROUNDS = 200

_GOLD = (np.sqrt(5.0) - 1.0) / 2.0


class GoldenBracket(NamedTuple):
    """The final brackets [lo, hi] and their two interior points x1 < x2 with f(x1), f(x2)."""

    lo: np.ndarray
    hi: np.ndarray
    x1: np.ndarray
    x2: np.ndarray
    f1: np.ndarray
    f2: np.ndarray

    @property
    def mid(self) -> np.ndarray:
        """Return the bracket midpoints."""
        return np.asarray(0.5 * (self.lo + self.hi))

    @property
    def best_x(self) -> np.ndarray:
        """Return the better interior point of each bracket."""
        return np.asarray(np.where(self.f1 < self.f2, self.x1, self.x2))

    @property
    def best_f(self) -> np.ndarray:
        """Return the function value at :attr:`best_x`."""
        return np.asarray(np.minimum(self.f1, self.f2))


def golden_section(func: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray,
                   iterations: int) -> GoldenBracket:
    """
    Minimize unimodal ``func`` on the brackets [lo, hi] by golden sections, all at once.

    ``func`` maps an array of points (one per bracket) to their values.
    """
    a, b = np.array(lo, dtype=float), np.array(hi, dtype=float)
    c, d = b - _GOLD * (b - a), a + _GOLD * (b - a)
    fc, fd = func(c), func(d)
    for _ in range(iterations):
        left = fc < fd
        b, a = np.where(left, d, b), np.where(left, a, c)
        new = np.where(left, b - _GOLD * (b - a), a + _GOLD * (b - a))
        fnew = func(new)
        c, d, fc, fd = (np.where(left, new, d), np.where(left, c, new),
                        np.where(left, fnew, fd), np.where(left, fc, fnew))
    return GoldenBracket(a, b, c, d, fc, fd)


def _new_points(points: List[float], known: np.ndarray, lo: float, hi: float,
                gap: float) -> List[float]:
    """Return the distinct ``points`` inside (lo, hi) at least ``gap`` from the ``known`` ones."""
    out: List[float] = []
    for x in points:
        taken = np.concatenate([known, out])
        if lo < x < hi and np.all(np.abs(taken - x) >= gap):
            out.append(float(x))
    return out


def _vertex(x: np.ndarray, f: np.ndarray) -> float:
    """Return the vertex of the parabola through three points with the middle one lowest."""
    (x0, x1, x2), (f0, f1, f2) = x, f
    num = (x1 - x0) ** 2 * (f1 - f2) - (x1 - x2) ** 2 * (f1 - f0)
    den = (x1 - x0) * (f1 - f2) - (x1 - x2) * (f1 - f0)
    return float(x1 - 0.5 * num / den) if den != 0 else float(x1)


def batched_minimum(func: Callable[[np.ndarray], np.ndarray], x: np.ndarray, f: np.ndarray,
                    xtol: float) -> Tuple[float, float]:
    """
    Return the minimum (x, f(x)) of a unimodal ``func`` within ``xtol``, a few points per call.

    ``x``, ``f``: points already evaluated (at least three, not all at one end) and their
    values. Each round takes the best point and its two neighbours (the bracket of the
    minimum), evaluates the vertex of their parabola and the points ``d`` either side of it,
    ``d`` a tenth of the vertex's last move (at least ``xtol``, at most a quarter of the
    bracket), and the bracket halves' midpoints when the last round did not shrink it three
    times; it stops when both neighbours of the best point are within ``xtol`` (the minimum
    of a unimodal function is then within ``xtol`` of it), with one more point at the vertex
    when that is more than ``xtol`` / 4 from the best. A best point at an end of the
    evaluated range is returned as it is (the caller decides whether to move the range).
    """
    xs, fs = [float(v) for v in np.ravel(x)], [float(v) for v in np.ravel(f)]
    last_vertex, last_width = None, np.inf
    for _ in range(_MAX_ROUNDS):
        order = np.argsort(xs)
        px, pf = np.asarray(xs)[order], np.asarray(fs)[order]
        i = int(np.argmin(pf))
        if i in (0, px.size - 1):
            break
        lo, hi = px[i - 1], px[i + 1]
        vertex = min(max(_vertex(px[i - 1:i + 2], pf[i - 1:i + 2]), lo), hi)
        if max(px[i] - lo, hi - px[i]) <= xtol:
            # Within xtol already; the vertex of the three closest points, when it is not
            # next to the best, is evaluated too (a more central answer for one more point).
            new = _new_points([vertex], px, lo, hi, 0.25 * xtol)
            if new:
                xs += new
                fs += [float(v) for v in np.asarray(func(np.asarray(new)))]
            break
        move = (hi - lo) if last_vertex is None else abs(vertex - last_vertex)
        # Just inside xtol: the round that brackets the vertex so closely is the last.
        d = min(max(0.1 * move, 0.999 * xtol), 0.25 * (hi - lo))
        trial = [vertex - d, vertex, vertex + d]
        if (hi - lo) * 3.0 > last_width:
            trial += [0.5 * (lo + px[i]), 0.5 * (px[i] + hi)]
        new = _new_points(trial, px, lo, hi, 0.25 * xtol)
        if not new:  # every candidate is within xtol / 4 of a point: the neighbours
            new = _new_points([px[i] - 0.5 * xtol, px[i] + 0.5 * xtol], px, lo, hi, 0.0)
        xs += new
        fs += [float(v) for v in np.asarray(func(np.asarray(new)))]
        last_vertex, last_width = vertex, hi - lo
    j = int(np.argmin(fs))
    return xs[j], fs[j]


def _inverse_root(x: np.ndarray, f: np.ndarray) -> float:
    """Return x at f = 0 of the polynomial x(f) through the points (Lagrange form)."""
    total = 0.0
    for j in range(x.size):
        others = np.delete(f, j)
        total += x[j] * float(np.prod(others / (others - f[j])))
    return total


def bracketed_root(func: Callable[[np.ndarray], np.ndarray], x: np.ndarray, f: np.ndarray,
                   xtol: float) -> float:
    """
    Return where ``func`` turns negative, within ``xtol``, a few points per call.

    ``x``, ``f``: points already evaluated, increasing, with f >= 0 at the first and f < 0 at
    the last; the root found is the first sign change (values may be inf: not interpolated,
    bisected). Each round inverts the interpolation through the bracket's ends and their outer
    neighbours (up to four points) and evaluates its root and the points ``d`` either side,
    ``d`` twice the difference between that root and the one of one point fewer (at least
    ``xtol`` / 2, at most a quarter of the bracket), with the bracket's midpoint when the last
    round did not shrink it three times. It stops
    when the bracket is at most ``xtol`` wide and returns the interpolated root inside it.
    """
    xs, fs = [float(v) for v in np.ravel(x)], [float(v) for v in np.ravel(f)]
    last_width = np.inf
    for _ in range(_MAX_ROUNDS):
        order = np.argsort(xs)
        px, pf = np.asarray(xs)[order], np.asarray(fs)[order]
        k = int(np.flatnonzero(pf < 0)[0])  # the first negative point; px[k - 1] is >= 0
        lo, hi = px[k - 1], px[k]
        near = np.arange(max(k - 2, 0), min(k + 2, px.size))
        near = near[np.argsort(np.abs(near - (k - 0.5)))]  # the ends first, then outwards
        near = near[np.isfinite(pf[near])]
        sx, sf = px[near], pf[near]
        distinct = np.sort(np.unique(sf, return_index=True)[1])
        sx, sf = sx[distinct], sf[distinct]
        if np.isfinite(pf[k - 1]):
            root = float(min(max(_inverse_root(sx, sf), lo), hi))
            spread = abs(root - _inverse_root(sx[:-1], sf[:-1])) if sx.size > 2 else hi - lo
        else:  # e.g. an unstable lambda (inf): bisection until both ends are finite
            root, spread = float(0.5 * (lo + hi)), hi - lo
        if hi - lo <= xtol:
            return root
        d = min(max(2.0 * spread, 0.5 * xtol), 0.25 * (hi - lo))
        trial = [root - d, root, root + d]
        if (hi - lo) * 3.0 > last_width:
            trial.append(0.5 * (lo + hi))
        new = _new_points(trial, px, lo, hi, 0.0) or [0.5 * (lo + hi)]
        xs += new
        fs += [float(v) for v in np.asarray(func(np.asarray(new)))]
        last_width = hi - lo
    raise RuntimeError('bracketed_root: no convergence')  # each round halves the bracket
