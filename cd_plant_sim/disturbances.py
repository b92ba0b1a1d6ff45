"""
Output disturbances d(t) added to the sheet profile (seed section 5, Fig. 6).

Each disturbance is a function of the sample index k returning an m-lane profile in the
output's units (lbs of basis weight for the paper machine). Randomness comes from the generator
handed in, so a seed fixes the whole run.
"""

from dataclasses import dataclass, field
from typing import Any, Mapping

from cd_core.model import read_vector
import numpy as np

__all__ = ['DISTURBANCES', 'Disturbance', 'make_disturbance', 'streak_profile']

DISTURBANCES = ('none', 'streak', 'step_profile', 'random_walk', 'sinusoid')

#: Default streak width: a Gaussian of 7.5 lanes standard deviation (1.5 actuator spacings
#: on the paper machine), about 3.5 actuator spacings at half height: "a few spacings wide".
DEFAULT_STREAK_WIDTH_LANES = 7.5


def streak_profile(n_lanes: int, amplitude: float = 1.0,
                   width_lanes: float = DEFAULT_STREAK_WIDTH_LANES,
                   centre_lane: float = -1.0) -> np.ndarray:
    """
    Return the streak of Fig. 6: a Gaussian bump on the middle lane.

    Parameters
    ----------
    n_lanes : int
        Number of sensor lanes m.
    amplitude : float
        Height of the bump (output units, lbs).
    width_lanes : float
        Standard deviation of the bump in lanes (> 0).
    centre_lane : float
        0-based centre lane; negative means the middle lane m // 2 (lane 325 of 650).

    """
    centre = n_lanes // 2 if centre_lane < 0 else centre_lane
    lanes = np.arange(n_lanes, dtype=float)
    return amplitude * np.exp(-0.5 * ((lanes - centre) / width_lanes) ** 2)


@dataclass
class Disturbance:
    """
    A disturbance profile sequence d_k, k = 0, 1, ... .

    Attributes
    ----------
    name : str
        One of :data:`DISTURBANCES`.
    base : numpy.ndarray
        The spatial shape (m,).
    sample_time_s : float
        Sample time T (s), for time-varying disturbances.
    period_s : float
        Temporal period of ``sinusoid`` (0 = constant in time).
    step_std : float
        Per-sample standard deviation of the ``random_walk`` increments.
    smoothing_lanes : float
        Spatial correlation (lanes) of the random-walk increments.

    """

    name: str
    base: np.ndarray
    sample_time_s: float
    rng: np.random.Generator
    period_s: float = 0.0
    step_std: float = 0.0
    smoothing_lanes: float = 0.0
    _walk: np.ndarray = field(default=None, repr=False)
    _walk_index: int = field(default=0, repr=False)

    def at(self, k: int) -> np.ndarray:
        """Return d_k; a random walk must be asked for k = 0, 1, 2, ... in order."""
        if self.name == 'sinusoid' and self.period_s > 0:
            return self.base * np.cos(2.0 * np.pi * k * self.sample_time_s / self.period_s)
        if self.name == 'random_walk':
            if self._walk is None or k < self._walk_index:
                self._walk, self._walk_index = self.base.copy(), 0
            while self._walk_index < k:
                self._walk = self._walk + self._increment()
                self._walk_index += 1
            return self._walk.copy()
        return self.base

    def _increment(self) -> np.ndarray:
        step = self.step_std * self.rng.standard_normal(self.base.size)
        if self.smoothing_lanes > 0:
            half = int(np.ceil(3 * self.smoothing_lanes))
            kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / self.smoothing_lanes) ** 2)
            step = np.convolve(step, kernel / np.sqrt(np.sum(kernel ** 2)), mode='same')
        return step


def make_disturbance(name: str, params: Mapping[str, Any], n_lanes: int,
                     sample_time_s: float, rng: np.random.Generator) -> Disturbance:
    """
    Build a disturbance from its name and parameters.

    Parameters
    ----------
    name : str
        One of :data:`DISTURBANCES`.
    params : mapping
        ``amplitude`` (output units, default 1), ``width_lanes``, ``centre_lane`` (streak),
        ``file`` or its ``values`` (step_profile), ``wavelength_lanes``, ``period_s``
        (sinusoid), ``step_std``,
        ``width_lanes`` as smoothing (random_walk). Missing keys take their defaults.
    n_lanes : int
        Number of sensor lanes m.
    sample_time_s : float
        Sample time T (s).
    rng : numpy.random.Generator
        Generator of the random walk.

    Raises
    ------
    ValueError
        For an unknown name or a bad parameter, saying which.

    """
    amplitude = float(params.get('amplitude', 1.0))
    width = float(params.get('width_lanes', DEFAULT_STREAK_WIDTH_LANES))
    if not np.isfinite(amplitude):
        raise ValueError('disturbance amplitude must be finite')
    if name == 'none':
        base = np.zeros(n_lanes)
    elif name == 'streak':
        if not width > 0:
            raise ValueError('streak width_lanes must be positive')
        base = streak_profile(n_lanes, amplitude, width, float(params.get('centre_lane', -1.0)))
    elif name == 'step_profile':
        if 'values' in params:
            base = amplitude * np.asarray(params['values'], dtype=float)
        elif params.get('file'):
            base = amplitude * read_vector(str(params['file']), n_lanes, 'disturbance profile')
        else:
            raise ValueError('disturbance step_profile needs a file (disturbance_file)')
    elif name == 'sinusoid':
        wavelength = float(params.get('wavelength_lanes', 50.0))
        if not wavelength > 0:
            raise ValueError('sinusoid wavelength_lanes must be positive')
        base = amplitude * np.sin(2.0 * np.pi * np.arange(n_lanes) / wavelength)
    elif name == 'random_walk':
        base = np.zeros(n_lanes)
    else:
        raise ValueError(f"disturbance '{name}' is unknown; use one of {', '.join(DISTURBANCES)}")
    period, step_std = float(params.get('period_s', 0.0)), float(params.get('step_std', 0.01))
    if not (period >= 0 and step_std >= 0):
        raise ValueError('period_s and step_std must be non-negative')
    return Disturbance(name=name, base=base, sample_time_s=sample_time_s, rng=rng,
                       period_s=period, step_std=step_std,
                       smoothing_lanes=width if name == 'random_walk' else 0.0)
