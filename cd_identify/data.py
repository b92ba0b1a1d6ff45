"""
The data of an identification experiment: profiles, actuator inputs, the excitation in them.

Sampling convention (that of ``plant_sim`` and of a scanner): profile ``y[k]`` is measured at
t_k = k T, and ``u[k]`` is the actuator input held over [t_k, t_{k+1}) (zero-order hold). The
excitation is the input's deviation from its first value, ``du[k] = u[k] - u[0]``; actuators
with identical deviation sequences (a group bumped together, or one PRBS on a group) share one
excitation signal, so a bump test on q groups has q signals however many actuators it moves.
Nothing here imports rclpy.
"""

from dataclasses import dataclass
from typing import List

import numpy as np

__all__ = ['Excitation', 'ExperimentData', 'IdentifyError', 'NoResponse', 'find_excitation']

#: Deviations below this fraction of the largest one count as no move (rounding of the wire).
_MOVE_TOLERANCE = 1e-9


class IdentifyError(ValueError):
    """Data that cannot be identified from, with the reason (nothing is written then)."""


class NoResponse(IdentifyError):
    """The profile does not respond to the excitation above the noise (the test says which)."""


@dataclass(frozen=True)
class ExperimentData:
    """
    Profiles and actuator inputs of one experiment, one row per sample.

    Attributes
    ----------
    profiles : numpy.ndarray
        y, shape (N, m), in measurement units.
    inputs : numpy.ndarray
        u, shape (N, n): actuator position held over [t_k, t_{k+1}), in actuator units.
    sample_time_s : float
        T (s).

    """

    profiles: np.ndarray
    inputs: np.ndarray
    sample_time_s: float

    def __post_init__(self) -> None:
        """Check shapes and values; raise IdentifyError saying what is wrong."""
        y = np.asarray(self.profiles, dtype=float)
        u = np.asarray(self.inputs, dtype=float)
        if y.ndim != 2 or u.ndim != 2:
            raise IdentifyError(f'profiles and inputs must be 2-D (samples x lanes/actuators), '
                                f'got {y.shape} and {u.shape}')
        if y.shape[0] != u.shape[0]:
            raise IdentifyError(f'{y.shape[0]} profiles but {u.shape[0]} input samples')
        if y.shape[0] < 10:
            raise IdentifyError(f'{y.shape[0]} samples are too few to identify from (>= 10)')
        for name, values in (('profiles', y), ('inputs', u)):
            bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
            if bad.size:
                raise IdentifyError(f'{name} hold NaN or Inf at {bad.size} sample(s), first at '
                                    f'sample {bad[0]}')
        if not (np.isfinite(self.sample_time_s) and self.sample_time_s > 0):
            raise IdentifyError(f'sample time must be positive, got {self.sample_time_s}')
        object.__setattr__(self, 'profiles', y)
        object.__setattr__(self, 'inputs', u)

    @property
    def n_samples(self) -> int:
        """Return N."""
        return self.profiles.shape[0]

    @property
    def n_lanes(self) -> int:
        """Return m."""
        return self.profiles.shape[1]

    @property
    def n_actuators(self) -> int:
        """Return n."""
        return self.inputs.shape[1]


@dataclass(frozen=True)
class Excitation:
    """
    The distinct excitation signals of an experiment.

    Attributes
    ----------
    signals : numpy.ndarray
        S, shape (N, q): the deviation sequence of each group.
    groups : list of numpy.ndarray
        The actuator indices of each group (same order as the columns of S).

    """

    signals: np.ndarray
    groups: List[np.ndarray]

    @property
    def excited(self) -> np.ndarray:
        """Return the sorted indices of every moved actuator."""
        return np.sort(np.concatenate(self.groups)) if self.groups else np.zeros(0, int)


def find_excitation(data: ExperimentData) -> Excitation:
    """
    Group the moved actuators by their deviation sequences.

    Raises
    ------
    IdentifyError
        When no actuator moved.

    """
    du = data.inputs - data.inputs[0]
    scale = float(np.max(np.abs(du))) if du.size else 0.0
    if scale == 0.0:
        raise IdentifyError('no excitation: no actuator moved during the experiment '
                            '(input deviations are all zero)')
    quantized = np.round(du / (scale * _MOVE_TOLERANCE)).astype(np.int64)
    moved = np.flatnonzero(np.any(quantized != 0, axis=0))
    _, first, inverse = np.unique(quantized[:, moved].T, axis=0, return_index=True,
                                  return_inverse=True)
    inverse = np.asarray(inverse).ravel()
    order = np.argsort(moved[first])  # groups in the order of their first actuator
    groups = [moved[inverse == g] for g in order]
    signals = np.column_stack([du[:, group].mean(axis=1) for group in groups])
    return Excitation(signals, groups)
