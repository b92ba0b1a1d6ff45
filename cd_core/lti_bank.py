"""
A bank of independent discrete-time SISO state-space systems, stepped together.

Used wherever one scalar transfer function acts on many channels: the plant's p(s) on every
actuator, the uncertainty weights of the perturbed plants, and the controller's one SISO
controller per singular mode (seed eq. 14, 25). One step costs O(c q^2) for c channels of order
q: vectorized over channels, no Python loop per channel.
"""

from typing import Callable, Optional, Tuple

from cd_core.lti import Lti
import numpy as np

__all__ = ['SisoBank']


def _einsum_rowdot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Return the row-wise dot products of x and y (numpy 1.x has no vecdot)."""
    return np.asarray(np.einsum('...i,...i->...', x, y))


#: numpy >= 2.0: one ufunc call for a batch of dot products (half einsum's call overhead);
#: numpy 1.x (e.g. Ubuntu 24.04's python3-numpy under a ROS install): einsum.
_rowdot: Callable[[np.ndarray, np.ndarray], np.ndarray] = getattr(np, 'vecdot', _einsum_rowdot)


class SisoBank:
    """
    c independent discrete SISO systems of a common order q.

    x[k+1] = A x[k] + B u[k],  y[k] = C x[k] + D u[k], channel by channel.

    Parameters
    ----------
    a, b, c, d : array_like
        Shapes (c, q, q), (c, q), (c, q), (c,). A channel of lower order is padded with
        zero states.
    sample_time_s : float
        Sample time in seconds, > 0: the bank is discrete (the arithmetic does not use it;
        :meth:`system` does).

    """

    def __init__(self, a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray,
                 sample_time_s: float) -> None:
        self.a = np.array(a, dtype=float)
        self.b = np.array(b, dtype=float)
        self.c = np.array(c, dtype=float)
        self.d = np.array(d, dtype=float)
        channels = self.d.shape[0] if self.d.ndim == 1 else -1
        order = self.b.shape[1] if self.b.ndim == 2 else -1
        expected = {'a': (channels, order, order), 'b': (channels, order),
                    'c': (channels, order), 'd': (channels,)}
        for name, shape in expected.items():
            if getattr(self, name).shape != shape or channels < 0:
                raise ValueError(f'SisoBank {name} has shape {getattr(self, name).shape}, '
                                 f'expected {shape} for {channels} channels of order {order}')
        self.sample_time_s = float(sample_time_s)
        if not (np.isfinite(self.sample_time_s) and self.sample_time_s > 0):
            raise ValueError(f'a SisoBank is discrete: sample_time_s must be > 0 s, got '
                             f'{sample_time_s!r}')
        self.state = np.zeros((channels, order))

    @classmethod
    def replicate(cls, system: Tuple[np.ndarray, ...], channels: int,
                  sample_time_s: float) -> 'SisoBank':
        """
        Return ``channels`` copies of the exact ZOH equivalent of a continuous (A, B, C, D).

        Raises
        ------
        ValueError
            For a system without states.

        """
        from scipy import signal  # lazily: 0.7 s of imports that only discretization needs
        if np.shape(system[0])[0] == 0:
            raise ValueError('a replicated filter needs at least one state')
        ad, bd, cd, dd, _ = signal.cont2discrete(tuple(system), sample_time_s, method='zoh')
        q = ad.shape[0]
        return cls(np.broadcast_to(ad, (channels, q, q)),
                   np.broadcast_to(bd.ravel(), (channels, q)),
                   np.broadcast_to(cd.ravel(), (channels, q)),
                   np.full(channels, float(np.ravel(dd)[0])), sample_time_s)

    @property
    def channels(self) -> int:
        """Return the number of channels c."""
        return int(self.d.shape[0])

    @property
    def order(self) -> int:
        """Return the common state order q."""
        return int(self.b.shape[1])

    def reset(self, state: Optional[np.ndarray] = None) -> None:
        """Set the state to zero, or to ``state`` of shape (c, q)."""
        self.state = np.zeros_like(self.state) if state is None else np.array(state, float)

    def output(self, u: np.ndarray) -> np.ndarray:
        """Return y[k] = C x[k] + D u[k] without advancing the state."""
        c, state = self.c, self.state
        if c.shape[1] == 1:  # first order: one product per channel, a third of a rowdot call
            y: np.ndarray = np.multiply(c[:, 0], state[:, 0])
        else:
            y = _rowdot(c, state)  # half the call overhead of einsum, per sample
        y += self.d * u
        return y

    def advance(self, u: np.ndarray) -> None:
        """
        Advance x[k+1] = A x[k] + B u[k] with the input u[k] actually applied.

        The new state is a new array: a caller holding the old one can restore it.
        """
        a = self.a
        # First order: A x is one product per channel (the rowdot's single term, exactly).
        state = a[:, 0] * self.state if a.shape[1] == 1 else _rowdot(a, self.state[:, None, :])
        state += self.b * u[:, None]
        self.state = state

    def step(self, u: np.ndarray) -> np.ndarray:
        """Return y[k] and advance the state with u[k], shape (c,) each."""
        u = np.asarray(u, dtype=float)
        y = self.output(u)
        self.advance(u)
        return y

    def system(self, channel: int = 0) -> Lti:
        """Return one channel as a discrete :class:`Lti` (dt = the bank's sample time)."""
        return Lti(self.a[channel], self.b[channel], self.c[channel], self.d[channel],
                   dt=self.sample_time_s)

    def dc_gain(self) -> np.ndarray:
        """Return each channel's steady-state gain C (I - A)^-1 B + D (inf at a pole z=1)."""
        eye = np.eye(self.order)
        gains = np.empty(self.channels)
        for i in range(self.channels):
            try:
                gains[i] = self.c[i] @ np.linalg.solve(eye - self.a[i], self.b[i]) + self.d[i]
            except np.linalg.LinAlgError:
                gains[i] = np.inf
        return gains

    def to_rows(self) -> np.ndarray:
        """Return one row per channel: A (row-major), B, C, D; shape (c, q^2 + 2q + 1)."""
        c, q = self.channels, self.order
        return np.hstack([self.a.reshape(c, q * q), self.b, self.c, self.d[:, None]])

    @classmethod
    def from_rows(cls, rows: np.ndarray, sample_time_s: float) -> 'SisoBank':
        """Inverse of :meth:`to_rows`; the order follows from the row length."""
        rows = np.asarray(rows, dtype=float)
        if rows.ndim != 2:
            raise ValueError(f'SisoBank rows must be 2-D, got shape {rows.shape}')
        width = rows.shape[1]
        q = int(round(np.sqrt(width) - 1))  # q^2 + 2q + 1 = (q + 1)^2
        if (q + 1) ** 2 != width:
            raise ValueError(f'a row of {width} coefficients is not (q + 1)^2 for any order q')
        c = rows.shape[0]
        return cls(rows[:, :q * q].reshape(c, q, q), rows[:, q * q:q * q + q],
                   rows[:, q * q + q:q * q + 2 * q], rows[:, -1], sample_time_s)
