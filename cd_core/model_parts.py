"""
The parts of a CD model: actuator beams, measured properties and their pairs.

A :class:`cd_core.model.CdModel` has one or more :class:`Beam` (actuator arrays), one or more
:class:`Measurement` (scanned properties) and one :class:`Pair` per (measurement, beam): the
block G_mb of the stacked interaction matrix (eq. 41-42 with the pair's gains), how it was made
(response shape, zone centres, gains, edge padding) and the pair's dynamics p(s) of eq. (28).
A single-beam file is one beam ``actuators`` and one measurement ``profile``. Nothing here
imports rclpy.
"""

from dataclasses import dataclass
from typing import Optional

from cd_core.model_forms import SpatialResponse
import numpy as np

__all__ = ['Beam', 'EDGE_PADDINGS', 'Measurement', 'Pair']

#: Edge paddings of a pair: ``reflect`` mirrors the response at the sheet edges, ``none`` cuts it.
EDGE_PADDINGS = ('reflect', 'none')


@dataclass(frozen=True)
class Beam:
    """
    One actuator beam: ``n_zones`` zones in ``units`` with per-zone range and bend limits.

    Attributes
    ----------
    name, units : str
        The beam's name and the units of its positions.
    n_zones : int
        Number of zones.
    minimum, maximum : numpy.ndarray
        Range of each zone (n_zones,), absolute positions (+-inf: none).
    max_move : numpy.ndarray
        Largest change per sample of each zone (n_zones,) (inf: none).
    max_bend1, max_bending : float
        Largest |first| and |second| difference inside the beam (inf: none).
    average_min, average_max : float
        Band of the beam's mean position (+-inf: none).
    spacing_mm : float or None
        Zone spacing across the machine (mm), when known.

    """

    name: str
    n_zones: int
    units: str
    minimum: np.ndarray
    maximum: np.ndarray
    max_move: np.ndarray
    max_bend1: float
    max_bending: float
    average_min: float = -np.inf
    average_max: float = np.inf
    spacing_mm: Optional[float] = None

    @property
    def span(self) -> np.ndarray:
        """Return the zones' ranges maximum - minimum (inf where unbounded)."""
        return np.asarray(self.maximum - self.minimum)


@dataclass(frozen=True)
class Measurement:
    """
    One measured property: ``n_bins`` bins, the sheet on bins ``first..last`` (0-based).

    ``target`` (n_bins,) in ``units``; ``weight`` scales the property in the stacked problem
    (per unit of the property, see :mod:`cd_design.stacked`); ``bin_width_mm`` (optional)
    places the bins across the machine (a single-beam file's ``geometry: lane_width_mm``).
    """

    name: str
    n_bins: int
    units: str
    first: int
    last: int
    target: np.ndarray
    weight: float
    bin_width_mm: Optional[float] = None

    @property
    def on_sheet(self) -> np.ndarray:
        """Return the mask of on-sheet bins (n_bins,)."""
        mask = np.zeros(self.n_bins, dtype=bool)
        mask[self.first:self.last + 1] = True
        return mask


@dataclass(frozen=True)
class Pair:
    """
    The response of measurement ``measurement`` to beam ``beam``.

    Attributes
    ----------
    measurement, beam : str
        The names of the pair's measurement and beam.
    block : numpy.ndarray
        G_mb (n_bins x n_zones), measurement units per actuator unit.
    theta_s, tau_s : float
        Dead time and time constant of the pair's p(s), eq. (28), seconds.
    response : SpatialResponse or None
        The spatial shape (None: ``response: none``, the beam does not act on it).
    centres : numpy.ndarray or None
        Centre bin of each zone's response (0-based, n_zones), None with no response.
    gains : numpy.ndarray or None
        Per-zone gains, the diagonal of Lambda_G (n_zones), None with no response.
    edge_padding : str
        One of :data:`EDGE_PADDINGS`.

    """

    measurement: str
    beam: str
    block: np.ndarray
    theta_s: float
    tau_s: float
    response: Optional[SpatialResponse] = None
    centres: Optional[np.ndarray] = None
    gains: Optional[np.ndarray] = None
    edge_padding: str = 'none'

    @property
    def active(self) -> bool:
        """Return True when the beam acts on the measurement (a non-zero block)."""
        return bool(np.any(self.block))

    @property
    def name(self) -> str:
        """Return ``measurement/beam``, the pair's name in messages."""
        return f'{self.measurement}/{self.beam}'
