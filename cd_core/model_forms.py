"""
The forms a model file describes: spatial responses, actuator mappings, units; the key check.

The responses: the paper's c_k of eq. (43) (``vanantwerp2001``), a table c_0, c_1, ... and the
damped cosine.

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
from typing import Any, Collection, Dict, Mapping, Optional

import numpy as np

__all__ = ['DampedCosine', 'MAPPING_RULES', 'ModelError', 'ModelUnits', 'RESPONSE_SHAPES',
           'SpatialResponse', 'check_keys', 'damped_cosine', 'mapping_basis',
           'paper_gain_profile', 'paper_response', 'shrinkage_centres']

#: Largest distance (lanes) at which the paper's actuator response is non-zero, eq. (43).
PAPER_RESPONSE_REACH = 38
#: Mapping rules a model file may give under ``actuator_centres: rule``.
MAPPING_RULES = ('uniform', 'list', 'shrinkage')
#: Normalisation of the cubic s (1 - s) (1 - 2 s): its largest value is 1 / (6 sqrt(3)).
_CUBIC_SCALE = 6.0 * math.sqrt(3.0)
#: Response shapes and the keys each takes besides ``shape``.
RESPONSE_SHAPES = {'vanantwerp2001': ('gain',), 'table': ('coefficients', 'gain'),
                   'damped_cosine': ('gain', 'width_lanes', 'attenuation', 'divergence')}


class ModelError(ValueError):
    """A model description that cannot be turned into a model, with the reason."""


def check_keys(cfg: Mapping[str, Any], known: Collection[str], where: str) -> None:
    """
    Refuse a mapping with a key outside ``known``, naming it and the known keys.

    Raises
    ------
    ModelError
        ``<where>: unknown key(s) [...] (known: [...])``; also when ``cfg`` is no mapping.

    """
    if not isinstance(cfg, Mapping):
        raise ModelError(f'{where} must be a mapping, got {cfg!r}')
    unknown = sorted(str(k) for k in cfg if k not in known)
    if unknown:
        raise ModelError(f'{where}: unknown key(s) {unknown} (known: {sorted(known)})')


def paper_response(distance_lanes: np.ndarray) -> np.ndarray:
    """
    Evaluate the paper's actuator response c_k of eq. (43).

    Parameters
    ----------
    distance_lanes : array_like
        Distance k >= 0 from the actuator's centre lane, in lanes (may be fractional).

    Returns
    -------
    numpy.ndarray
        c_k (dimensionless shape), zero beyond k = 38.

    """
    k = np.abs(np.asarray(distance_lanes, dtype=float))
    tail_coefficients = [-1.3178e-8, 2.1221e-6, -1.4006e-4, 4.8607e-3, -9.4066e-2, 0.97362,
                         -4.3108]
    out = np.where(k <= 10.0, 1.0 - 0.1322 * k, np.polyval(tail_coefficients, k))
    # The integer rule of the model note: k = 11..38 uses the polynomial; between 10 and 11
    # the two pieces are joined linearly so that fractional centres stay continuous.
    between = (k > 10.0) & (k < 11.0)
    if np.any(between):
        c10, c11 = 1.0 - 1.322, np.polyval(tail_coefficients, 11.0)
        out = np.where(between, c10 + (k - 10.0) * (c11 - c10), out)
    return np.where(k <= PAPER_RESPONSE_REACH, out, 0.0)


def paper_gain_profile(n_actuators: int = 130) -> np.ndarray:
    """
    Return the reconstructed actuator gains Lambda_G of eq. (44).

    The seed's eq. (44) is legible only for i = 1..10; the rest is the project's documented
    reconstruction (``paper_machine_model.md``): a cosine rise with zero end slopes to 1.0 at
    i = 44, 1.0 across the middle and the mirror image on the far edge.

    Parameters
    ----------
    n_actuators : int
        Must be 130, the machine the reconstruction describes.

    Returns
    -------
    numpy.ndarray
        Gains (dimensionless), shape (130,).

    """
    if n_actuators != 130:
        raise ModelError(f'gain_profile paper_reconstruction is defined for 130 actuators, '
                         f'not {n_actuators}; give gain_profile shape: list instead')
    i = np.arange(1, 131, dtype=float)
    edge = 7.4167e-4 * i ** 2 - 2.1971e-3 * i + 0.3015
    g10 = edge[9]
    rise = g10 + (1.0 - g10) * (1.0 - np.cos(np.pi * (i - 10.0) / 34.0)) / 2.0
    gains = np.where(i <= 10, edge, np.where(i <= 43, rise, 1.0))
    left = gains[:65]
    return np.concatenate([left, left[::-1]])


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


@dataclass(frozen=True, eq=False)
class SpatialResponse:
    """
    One pair's spatial response c(x) against the signed distance x (lanes or bins).

    Attributes
    ----------
    shape : str
        ``vanantwerp2001`` (eq. 43), ``table`` or ``damped_cosine``.
    gain : float
        Multiplies the shape (the damped cosine's own g for ``damped_cosine``).
    coefficients : numpy.ndarray or None
        The table c_0, c_1, ... (linear interpolation, zero beyond), for ``table``.
    damped : DampedCosine or None
        The damped cosine, for ``damped_cosine``.

    """

    shape: str
    gain: float = 1.0
    coefficients: Optional[np.ndarray] = None
    damped: Optional[DampedCosine] = None

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any], where: str,
                  default_shape: str) -> 'SpatialResponse':
        """Return the response a ``response`` mapping describes; ModelError names the fault."""
        shape = cfg.get('shape', default_shape) if isinstance(cfg, Mapping) else None
        if shape not in RESPONSE_SHAPES:
            raise ModelError(f"{where}: response shape '{shape}' is unknown (use "
                             f"{', '.join(RESPONSE_SHAPES)})")
        check_keys(cfg, ('shape',) + RESPONSE_SHAPES[shape], f'{where} response')
        try:
            gain = float(cfg.get('gain', 1.0))
            if shape == 'damped_cosine':
                damped = DampedCosine.from_dict(cfg)
                return cls(shape, damped.gain, damped=damped)
        except (TypeError, ValueError) as err:
            raise ModelError(f'{where}: {err}') from err
        if not math.isfinite(gain):
            raise ModelError(f'{where}: the response gain must be finite')
        if shape == 'table':
            table = np.asarray(cfg.get('coefficients', []), dtype=float)
            if table.ndim != 1 or table.size < 1 or not np.all(np.isfinite(table)):
                raise ModelError(f'{where}: response table needs finite coefficients c_0, c_1, '
                                 '...')
            return cls(shape, gain, coefficients=table)
        return cls(shape, gain)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Return c(x) at signed distances x."""
        if self.damped is not None:
            return self.damped(x)
        k = np.abs(np.asarray(x, dtype=float))
        if self.coefficients is not None:
            table = self.coefficients
            return np.asarray(self.gain * np.interp(k, np.arange(table.size, dtype=float), table,
                                                    right=0.0))
        return self.gain * paper_response(k)

    def to_dict(self) -> Dict[str, Any]:
        """Return the ``response`` mapping of a model file."""
        if self.damped is not None:
            return self.damped.to_dict()
        out: Dict[str, Any] = {'shape': self.shape}
        if self.coefficients is not None:
            out['coefficients'] = [float(c) for c in self.coefficients]
        if self.gain != 1.0:
            out['gain'] = float(self.gain)
        return out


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
