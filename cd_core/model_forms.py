"""
Model forms of identified machines: the damped-cosine response, mappings with shrinkage, units.

The damped cosine is the parametric spatial response used by industrial CD identification
(Gorinevsky and Gheorghe, IEEE TCST 11(5), 2003): with gain g, width xi (lanes), attenuation a
and divergence b,

    b(x) = g/2 [exp(-a ((x + b xi)/xi)^2) cos(pi (x + b xi)/xi)
                + exp(-a ((x - b xi)/xi)^2) cos(pi (x - b xi)/xi)],

x the distance (lanes) from the actuator's centre. The mapping puts actuator j (0-based) at lane

    c(s) = c_first + (c_last - c_first) s + bow 4 s (1 - s)
           + shrinkage 6 sqrt(3) s (1 - s) (1 - 2 s)

with s = j / (n - 1): edge offsets (the first and last centres) plus a cubic across the sheet.
``bow`` is the displacement (lanes) at the middle; ``shrinkage`` the largest displacement of the
antisymmetric cubic (lanes; positive pulls the actuators near both edges towards the middle, as
a sheet that shrinks more at its edges does). Nothing here imports rclpy.
"""

from dataclasses import dataclass
import math
from typing import Any, Dict, Mapping, Optional

import numpy as np

__all__ = ['DampedCosine', 'MAPPING_RULES', 'ModelUnits', 'damped_cosine',
           'mapping_basis', 'shrinkage_centres']

#: Mapping rules a model file may give under ``actuator_centres: rule``.
MAPPING_RULES = ('uniform', 'list', 'shrinkage')
#: Normalisation of the cubic s (1 - s) (1 - 2 s): its largest value is 1 / (6 sqrt(3)).
_CUBIC_SCALE = 6.0 * math.sqrt(3.0)


def damped_cosine(x: np.ndarray, width: float, attenuation: float, divergence: float,
                  gain: float = 1.0) -> np.ndarray:
    """
    Evaluate the damped-cosine response b(x) at distances x (lanes) from the centre.

    Parameters
    ----------
    x : array_like
        Signed distance from the actuator's centre lane (lanes).
    width : float
        xi (lanes), > 0.
    attenuation : float
        a (dimensionless), >= 0.
    divergence : float
        b (dimensionless).
    gain : float
        g (measurement units per actuator unit).

    Returns
    -------
    numpy.ndarray
        b(x), same shape as x.

    """
    x = np.asarray(x, dtype=float)
    plus = (x + divergence * width) / width
    minus = (x - divergence * width) / width
    return np.asarray(0.5 * gain * (np.exp(-attenuation * plus ** 2) * np.cos(np.pi * plus)
                                    + np.exp(-attenuation * minus ** 2) * np.cos(np.pi * minus)))


@dataclass(frozen=True)
class DampedCosine:
    """
    The damped-cosine response of a model file (``response: {shape: damped_cosine}``).

    Attributes
    ----------
    gain : float
        g (measurement units per actuator unit); the model's gain profile multiplies it.
    width_lanes : float
        xi (lanes), > 0.
    attenuation : float
        a, >= 0.
    divergence : float
        b.

    """

    gain: float
    width_lanes: float
    attenuation: float
    divergence: float

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any]) -> 'DampedCosine':
        """Return the response a ``response`` mapping describes; ValueError says what is wrong."""
        try:
            out = cls(float(cfg.get('gain', 1.0)), float(cfg['width_lanes']),
                      float(cfg.get('attenuation', 0.0)), float(cfg.get('divergence', 0.0)))
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f'damped_cosine response lacks or mangles {err}') from err
        values = (out.gain, out.width_lanes, out.attenuation, out.divergence)
        if not all(math.isfinite(v) for v in values):
            raise ValueError('damped_cosine parameters must be finite')
        if out.width_lanes <= 0 or out.attenuation < 0:
            raise ValueError('damped_cosine needs width_lanes > 0 and attenuation >= 0')
        return out

    def to_dict(self) -> Dict[str, Any]:
        """Return the ``response`` mapping of a model file."""
        return {'shape': 'damped_cosine', 'gain': self.gain, 'width_lanes': self.width_lanes,
                'attenuation': self.attenuation, 'divergence': self.divergence}

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Return b(x) at signed distances x (lanes)."""
        return damped_cosine(x, self.width_lanes, self.attenuation, self.divergence, self.gain)


def mapping_basis(n_actuators: int) -> np.ndarray:
    """
    Return the basis of the shrinkage mapping, shape (n, 4).

    Columns: 1 - s, s (the edge offsets c_first, c_last), 4 s (1 - s) (bow) and
    6 sqrt(3) s (1 - s) (1 - 2 s) (shrinkage), s = j / (n - 1).
    """
    s = np.arange(n_actuators, dtype=float) / max(n_actuators - 1, 1)
    return np.column_stack([1.0 - s, s, 4.0 * s * (1.0 - s),
                            _CUBIC_SCALE * s * (1.0 - s) * (1.0 - 2.0 * s)])


def shrinkage_centres(cfg: Mapping[str, Any], n_actuators: int, n_lanes: int) -> np.ndarray:
    """
    Return the centres of ``actuator_centres: {rule: shrinkage, ...}`` (0-based lanes).

    Keys: ``first_centre_lane`` and ``last_centre_lane`` (default: the uniform mapping's),
    ``bow`` and ``shrinkage`` (lanes, default 0).
    """
    spacing = n_lanes / n_actuators
    first = float(cfg.get('first_centre_lane', (spacing - 1.0) / 2.0))
    last = float(cfg.get('last_centre_lane', first + spacing * (n_actuators - 1)))
    coefficients = np.array([first, last, float(cfg.get('bow', 0.0)),
                             float(cfg.get('shrinkage', 0.0))])
    return np.asarray(mapping_basis(n_actuators) @ coefficients)


@dataclass(frozen=True)
class ModelUnits:
    """
    Units and geometry of a model file (``units:`` and ``geometry:``), all optional.

    Attributes
    ----------
    actuator, measurement : str
        Units of the actuator positions and of the profile ('' when not stated).
    lane_width_mm, actuator_spacing_mm : float or None
        Width of one sensor lane and spacing of the actuators, in mm.

    """

    actuator: str = ''
    measurement: str = ''
    lane_width_mm: Optional[float] = None
    actuator_spacing_mm: Optional[float] = None

    @classmethod
    def from_dict(cls, units: Mapping[str, Any], geometry: Mapping[str, Any]) -> 'ModelUnits':
        """Return the units of a model file; ValueError for a non-positive length."""
        lengths = []
        for key in ('lane_width_mm', 'actuator_spacing_mm'):
            value = geometry.get(key)
            if value is not None:
                value = float(value)
                if not (math.isfinite(value) and value > 0):
                    raise ValueError(f'geometry {key} must be a positive length in mm')
            lengths.append(value)
        return cls(str(units.get('actuator', '')), str(units.get('measurement', '')),
                   *lengths)

    def to_dict(self) -> Dict[str, Any]:
        """Return the ``units`` and ``geometry`` entries of a model file (empty ones left out)."""
        out: Dict[str, Any] = {}
        units = {k: v for k, v in (('actuator', self.actuator),
                                   ('measurement', self.measurement)) if v}
        if units:
            out['units'] = units
        geometry = {k: v for k, v in (('lane_width_mm', self.lane_width_mm),
                                      ('actuator_spacing_mm', self.actuator_spacing_mm))
                    if v is not None}
        if geometry:
            out['geometry'] = geometry
        return out
