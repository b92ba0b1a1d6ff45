"""
State-space systems that carry their sample time; the package's one frequency-response evaluator.

:class:`Lti` is (A, B, C, D) with ``dt``: 0 for a continuous system (s in rad/s), the sample time
in seconds for a discrete one (z). A function that needs a discrete system calls
:meth:`Lti.require_discrete` and refuses a continuous one (and the other way round), so a
continuous controller cannot be put into the sampled loop by mistake. An :class:`Lti` unpacks as
``a, b, c, d = system`` like the plain tuples it replaces.

:func:`ss_response` evaluates C (xI - A)^-1 B + D at complex points x (s or z), vectorized over
the points (:func:`responses`: many systems of one order at once); :meth:`Lti.response`
evaluates a system at j omega (continuous) or e^{j omega dt} (discrete). Every frequency
response of a state-space system in the package goes through it.
"""

from dataclasses import dataclass
from functools import lru_cache
import math
from typing import Iterator, Optional, Sequence, Tuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['Abcd', 'Lti', 'responses', 'ss_response']

#: A state-space quadruple (A, B, C, D) without a sample time.
Abcd = Tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def ss_response(a: ArrayLike, b: ArrayLike, c: ArrayLike, d: ArrayLike,
                x: ArrayLike) -> NDArray[np.complex128]:
    """
    Return C (x I - A)^-1 B + D at the complex points x (s or z), shape (N, outputs, inputs).

    Parameters
    ----------
    a, b, c, d : array_like
        The realization; 1-D B and C are taken as a column and a row, a scalar D as 1 x 1.
    x : array_like
        The points, any shape (flattened to N).

    """
    points = np.asarray(x, dtype=complex).ravel()
    a2, b2, c2, d2 = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (a, b, c, d))
    if b2.shape[0] == 1 and a2.shape[0] > 1:
        b2 = b2.T
    if not a2.size:
        return np.broadcast_to(d2.astype(complex), (points.size,) + d2.shape).copy()
    out: NDArray[np.complex128] = responses([(a2, b2, c2, d2)], points[None])[0]
    return out


def responses(systems: Sequence[Abcd], x: ArrayLike) -> NDArray[np.complex128]:
    """
    Return K systems of one order at their own points: x (K, N) -> (K, N, outputs, inputs).

    A = Q T Q^H (complex Schur, backward stable, cached per A): (x I - T) is triangular at every
    point, so one back substitution vectorized over all systems and points replaces a solve per
    point. The systems share their state, input and output dimensions (2-D realizations).
    """
    points = np.asarray(x, dtype=complex)
    a, b, c, d = (np.array([s[k] for s in systems], dtype=float) for k in range(4))
    n = a.shape[1]
    if n == 0:
        return np.asarray(np.broadcast_to(d[:, None].astype(complex), points.shape + d.shape[1:]))
    forms = [_schur(ak.tobytes(), n) for ak in a]
    t, q = np.array([f[0] for f in forms]), np.array([f[1] for f in forms])
    rhs = np.conj(np.swapaxes(q, 1, 2)) @ b  # (K, n, inputs)
    inverse = 1.0 / (points[:, :, None] - np.diagonal(t, axis1=1, axis2=2)[:, None, :])
    y = np.empty(points.shape + (n, b.shape[2]), dtype=complex)  # (K, N, n, inputs)
    for i in range(n - 1, -1, -1):
        acc = rhs[:, None, i, :]
        if i < n - 1:
            acc = acc + (t[:, None, None, i, i + 1:] @ y[:, :, i + 1:, :])[:, :, 0, :]
        y[:, :, i, :] = acc * inverse[:, :, i, None]
    out: NDArray[np.complex128] = (c @ q)[:, None] @ y + d[:, None]
    return out


@lru_cache(maxsize=256)
def _schur(a_bytes: bytes, n: int) -> Tuple[NDArray[np.complex128], NDArray[np.complex128]]:
    """Return the complex Schur form (T, Q) of A (given by its bytes: searches reuse it)."""
    a = np.frombuffer(a_bytes, dtype=float).reshape(n, n)
    if not np.any(np.tril(a, -1)):  # already triangular (e.g. diagonal controllers)
        return a.astype(complex), np.eye(n, dtype=complex)
    from scipy.linalg import schur
    t, q = schur(a, output='complex')
    return t, q


@dataclass(frozen=True, eq=False)
class Lti:
    """
    A linear time-invariant state-space system with its sample time.

    Attributes
    ----------
    a, b, c, d : numpy.ndarray
        2-D realization, shapes (q, q), (q, inputs), (outputs, q), (outputs, inputs).
    dt : float
        0 for continuous time (s in rad/s); the sample time in seconds (> 0) for discrete time.

    """

    a: NDArray[np.float64]
    b: NDArray[np.float64]
    c: NDArray[np.float64]
    d: NDArray[np.float64]
    dt: float = 0.0

    def __post_init__(self) -> None:
        """Make the matrices 2-D float arrays and check their shapes and the sample time."""
        d = np.atleast_2d(np.asarray(self.d, dtype=float))
        a = np.atleast_2d(np.asarray(self.a, dtype=float))
        q = a.shape[0] if a.size else 0
        if q == 0:
            a, b, c = np.zeros((0, 0)), np.zeros((0, d.shape[1])), np.zeros((d.shape[0], 0))
        else:  # a vector B is a column, a vector C a row (SISO)
            b = np.asarray(self.b, dtype=float)
            c = np.asarray(self.c, dtype=float)
            b = b.reshape(q, -1) if b.ndim == 1 else b
            c = c.reshape(-1, q) if c.ndim == 1 else c
        if a.shape != (q, q) or b.shape != (q, d.shape[1]) or c.shape != (d.shape[0], q):
            raise ValueError(f'Lti shapes do not fit: A {a.shape}, B {b.shape}, C {c.shape}, '
                             f'D {d.shape}')
        dt = float(self.dt)
        if not (math.isfinite(dt) and dt >= 0):
            raise ValueError(f'Lti dt must be 0 (continuous) or a sample time > 0 s, got {dt}')
        for name, value in (('a', a), ('b', b), ('c', c), ('d', d), ('dt', dt)):
            object.__setattr__(self, name, value)

    def __iter__(self) -> Iterator[NDArray[np.float64]]:
        """Unpack as ``a, b, c, d``."""
        return iter((self.a, self.b, self.c, self.d))

    @property
    def is_discrete(self) -> bool:
        """Return whether the system is discrete (dt > 0)."""
        return self.dt > 0

    @property
    def order(self) -> int:
        """Return the number of states q."""
        return int(self.a.shape[0])

    def require_discrete(self, sample_time_s: Optional[float] = None,
                         what: str = 'system') -> 'Lti':
        """
        Return self if it is discrete (at ``sample_time_s`` when given); raise otherwise.

        Raises
        ------
        ValueError
            For a continuous system, or one sampled at another sample time.

        """
        if not self.is_discrete:
            raise ValueError(f'{what} must be a discrete-time system, got a continuous one '
                             '(dt = 0): discretize it first')
        if sample_time_s is not None and not math.isclose(self.dt, float(sample_time_s),
                                                          rel_tol=1e-12):
            raise ValueError(f'{what} is sampled at {self.dt} s, not at {sample_time_s} s')
        return self

    def require_continuous(self, what: str = 'system') -> 'Lti':
        """Return self if it is continuous; raise ValueError for a discrete system."""
        if self.is_discrete:
            raise ValueError(f'{what} must be a continuous-time system, got a discrete one '
                             f'(dt = {self.dt} s)')
        return self

    def at(self, points: ArrayLike) -> NDArray[np.complex128]:
        """Return C (x I - A)^-1 B + D at complex points x (s or z, as the system's dt says)."""
        return ss_response(self.a, self.b, self.c, self.d, points)

    def response(self, omega_rad_s: ArrayLike) -> NDArray[np.complex128]:
        """Return the frequency response at omega (rad/s): s = j omega or z = e^{j omega dt}."""
        omega = np.asarray(omega_rad_s, dtype=float)
        points = np.exp(1j * omega * self.dt) if self.is_discrete else 1j * omega
        return ss_response(self.a, self.b, self.c, self.d, points)
