"""
Vectorized golden-section search: many independent unimodal minimizations at once.

Used by the non-smooth refinement of the D-scales (:mod:`cd_design.mu`) and by the per-point
IMC lambda of the full-block scale table (:mod:`cd_design.full_block_scales`). Each bracket
[lo, hi] shrinks by 0.618 per iteration, one function evaluation (vectorized over all brackets)
each.
"""

from typing import Callable, NamedTuple

import numpy as np

__all__ = ['GoldenBracket', 'golden_section']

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
