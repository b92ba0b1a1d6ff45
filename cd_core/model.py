"""
The cross-directional process model: beams x measurements, a single beam the 1 x 1 case.

A model of a sheet or film process has B actuator beams and M measured properties; its stacked
interaction matrix

    G = [[G_11 ... G_1B], ..., [G_M1 ... G_MB]],   y = G u + d,

has one block row per measurement (its bins) and one block column per beam (its zones). The block
G_mb is the spatial response of eq. (41)-(42), P_CD = C Lambda_G, of that pair, with the pair's
dynamics p(s) = exp(-theta s) / (tau s + 1) of eq. (28); a single-beam machine is y(s) = p(s)
P_CD u(s) (seed eq. 40). Times are in seconds (REP 103).

A model is described by a YAML file of either kind (``config/models/*.yaml``, parsed by
:mod:`cd_core.model_file`); :func:`load_model` takes a path or the name of a shipped model.
Nothing here imports rclpy.
"""

from dataclasses import dataclass, field
import hashlib
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

from cd_core.limits import ActuatorLimits
from cd_core.model_file import (config_dirs, find_model_file, parse_model, read_model_file,
                                response_block)
from cd_core.model_forms import (DampedCosine, ModelError, ModelUnits, paper_gain_profile,
                                 paper_response)
from cd_core.model_parts import Beam, Measurement, Pair
import numpy as np
import yaml

__all__ = ['Beam', 'CdModel', 'Measurement', 'ModelError', 'Pair', 'load_model',
           'model_from_dict', 'model_units', 'config_dirs', 'paper_gain_profile', 'paper_response',
           'read_model_file', 'read_vector', 'zone_positions']


@dataclass(frozen=True)
class CdModel:
    """
    A CD process of several beams and measurements; :meth:`interaction_matrix` stacks the pairs.

    The single-beam view (``n_actuators``, ``n_lanes``, ``theta_s``, ``tau_s``, ``dynamics``,
    ``fingerprint``) is defined for every model on the stacked vectors; what belongs to one
    pair (``actuator_centres``, ``gains``, ``response``, ``response_matrix``, ``units``,
    ``damped_cosine``, ``response_coefficients``) is defined for a 1 x 1 model and raises
    :class:`ModelError` naming the pairs otherwise (read ``pair(m, b)`` then).

    Attributes
    ----------
    name : str
        Model name.
    beams, measurements : tuple
        :class:`Beam` and :class:`Measurement` in stacking order.
    pairs : tuple of Pair
        One per (measurement, beam), measurements outer, beams inner.

    """

    name: str
    beams: Tuple[Beam, ...]
    measurements: Tuple[Measurement, ...]
    pairs: Tuple[Pair, ...]
    _cache: Dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_zones(self) -> int:
        """Return the number of actuator zones of all beams, n."""
        return sum(b.n_zones for b in self.beams)

    @property
    def n_bins(self) -> int:
        """Return the number of bins of all measurements, m."""
        return sum(m.n_bins for m in self.measurements)

    @property
    def is_single(self) -> bool:
        """Return True for one beam and one measurement (a 1 x 1 model)."""
        return len(self.pairs) == 1

    def beam_slices(self) -> List[slice]:
        """Return each beam's slice of the stacked actuator vector."""
        return _slices([b.n_zones for b in self.beams])

    def measurement_slices(self) -> List[slice]:
        """Return each measurement's slice of the stacked profile."""
        return _slices([m.n_bins for m in self.measurements])

    def pair(self, measurement: str, beam: str) -> Pair:
        """Return the pair of a measurement and a beam by name; ModelError when there is none."""
        for p in self.pairs:
            if p.measurement == measurement and p.beam == beam:
                return p
        raise ModelError(f"model '{self.name}' has no pair {measurement}/{beam} (pairs: "
                         f"{', '.join(p.name for p in self.pairs)})")

    def interaction_matrix(self) -> np.ndarray:
        """
        Return the stacked G (m x n) of eq. (41) per pair, computed once and cached.

        Measurement units per actuator unit. The returned array is read-only: a model is a value.
        """
        if 'G' not in self._cache:
            matrix = np.block([[self.pair(m.name, b.name).block for b in self.beams]
                               for m in self.measurements])
            matrix.setflags(write=False)
            self._cache['G'] = matrix
        return np.asarray(self._cache['G'])

    def target(self) -> np.ndarray:
        """Return the stacked target profile (m,)."""
        return np.concatenate([m.target for m in self.measurements])

    def on_sheet(self) -> np.ndarray:
        """Return the stacked on-sheet mask (m,)."""
        return np.concatenate([m.on_sheet for m in self.measurements])

    def limits(self) -> ActuatorLimits:
        """Return the per-zone limits of the stacked actuator vector (actuator units)."""
        return ActuatorLimits(lower=np.concatenate([b.minimum for b in self.beams]),
                              upper=np.concatenate([b.maximum for b in self.beams]),
                              max_move=np.concatenate([b.max_move for b in self.beams]),
                              sizes=tuple(b.n_zones for b in self.beams),
                              max_bend1=tuple(b.max_bend1 for b in self.beams),
                              max_bending=tuple(b.max_bending for b in self.beams),
                              average_min=tuple(b.average_min for b in self.beams),
                              average_max=tuple(b.average_max for b in self.beams))

    def common_dynamics(self) -> Tuple[float, float]:
        """
        Return (theta_s, tau_s) shared by every pair with a response.

        Raises
        ------
        ModelError
            When the pairs' dynamics differ: the per-mode robust design of the paper needs one
            scalar p(s) for the whole stacked plant (see :mod:`cd_design.stacked`).

        """
        active = [p for p in self.pairs if p.active] or list(self.pairs)
        found = sorted({(p.theta_s, p.tau_s) for p in active})
        if len(found) > 1:
            listed = ', '.join(f'{p.name}: theta {p.theta_s:g} s, tau {p.tau_s:g} s'
                               for p in active)
            raise ModelError(f'the pairs have different dynamics ({listed}); the per-mode design '
                             'needs one p(s) for all pairs')
        return found[0]

    # The single-beam view.
    @property
    def n_actuators(self) -> int:
        """Return n, the length of the stacked actuator vector (all beams' zones)."""
        return self.n_zones

    @property
    def n_lanes(self) -> int:
        """Return m, the length of the stacked profile (all measurements' bins)."""
        return self.n_bins

    @property
    def theta_s(self) -> float:
        """Return the dead time (s) of p(s): the pairs' common one (ModelError if they differ)."""
        return self.common_dynamics()[0]

    @property
    def tau_s(self) -> float:
        """Return the time constant (s) of p(s): the pairs' common one (ModelError otherwise)."""
        return self.common_dynamics()[1]

    def dynamics(self, s: np.ndarray) -> np.ndarray:
        """Return p(s) = exp(-theta s) / (tau s + 1) of eq. (28), s in rad/s (common p(s))."""
        theta, tau = self.common_dynamics()
        s = np.asarray(s, dtype=complex)
        return np.exp(-theta * s) / (tau * s + 1.0)

    def fingerprint(self) -> str:
        """
        Return a SHA-256 hex digest of G and the dynamics: two equal models match.

        A 1 x 1 model (or any with one p(s)) hashes G, theta and tau; a model with several
        beams or measurements also hashes the beam and measurement sizes and weights, and,
        when the pairs' dynamics differ, each pair's.
        """
        digest = hashlib.sha256()
        digest.update(np.ascontiguousarray(self.interaction_matrix()).tobytes())
        try:
            digest.update(np.array(self.common_dynamics()).tobytes())
        except ModelError:
            digest.update(np.array([(p.theta_s, p.tau_s) for p in self.pairs]).tobytes())
        if not self.is_single:
            digest.update(np.array([b.n_zones for b in self.beams]
                                   + [m.n_bins for m in self.measurements]).tobytes())
            digest.update(np.array([m.weight for m in self.measurements]).tobytes())
        return digest.hexdigest()

    def single_pair(self, what: str = 'this') -> Pair:
        """Return the only pair of a 1 x 1 model; ModelError naming the pairs otherwise."""
        if not self.is_single:
            raise ModelError(f"{what} is one pair's and model '{self.name}' has "
                             f"{len(self.pairs)} ({', '.join(p.name for p in self.pairs)}): "
                             'read model.pair(measurement, beam)')
        return self.pairs[0]

    def _acting_pair(self, what: str) -> Pair:
        pair = self.single_pair(what)
        if pair.response is None or pair.centres is None or pair.gains is None:
            raise ModelError(f'{what}: pair {pair.name} has no response')
        return pair

    @property
    def actuator_centres(self) -> np.ndarray:
        """Return the centre lane of each actuator's response (0-based lanes), 1 x 1 only."""
        return np.asarray(self._acting_pair('actuator_centres').centres)

    @property
    def gains(self) -> np.ndarray:
        """Return the actuator gains, the diagonal of Lambda_G (n,), 1 x 1 only."""
        return np.asarray(self._acting_pair('gains').gains)

    @property
    def units(self) -> ModelUnits:
        """Return the units of actuators and measurements, lane width and spacing, 1 x 1 only."""
        beam, meas = self.beams[0], self.measurements[0]
        self.single_pair('units')
        return ModelUnits(beam.units, meas.units, meas.bin_width_mm, beam.spacing_mm)

    @property
    def damped_cosine(self) -> Optional[DampedCosine]:
        """Return the damped-cosine response of a 1 x 1 model, None for another shape."""
        return self._acting_pair('damped_cosine').response.damped  # type: ignore[union-attr]

    @property
    def response_coefficients(self) -> Optional[np.ndarray]:
        """Return the table c_0, c_1, ... of a 1 x 1 model, None for another shape."""
        pair = self._acting_pair('response_coefficients')
        return pair.response.coefficients  # type: ignore[union-attr]

    def response(self, distance_lanes: np.ndarray) -> np.ndarray:
        """Return the spatial response c(k) at distances k (lanes) from a centre, 1 x 1 only."""
        return self._acting_pair('response').response(distance_lanes)  # type: ignore[misc]

    def response_matrix(self) -> np.ndarray:
        """Return C of eq. (41)-(42) (m x n, without the gains), 1 x 1 only."""
        pair = self._acting_pair('response_matrix')
        return response_block(pair.response, pair.centres,  # type: ignore[arg-type]
                              self.measurements[0], pair.edge_padding)


def _slices(sizes: Sequence[int]) -> List[slice]:
    edges = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def zone_positions(model: CdModel, positions: Optional[np.ndarray] = None,
                   limits: Optional[ActuatorLimits] = None) -> np.ndarray:
    """Return the starting positions: ``positions`` checked, or mid-range (0 if unbounded)."""
    if positions is None:
        bounds = model.limits() if limits is None else limits  # the given, else the model's
        low, high = (np.broadcast_to(v, (model.n_zones,)) for v in (bounds.lower, bounds.upper))
        bounded = np.isfinite(low) & np.isfinite(high)
        middle = 0.5 * (np.where(bounded, low, 0.0) + np.where(bounded, high, 0.0))
        return np.where(bounded, middle, np.clip(0.0, low, high))
    positions = np.asarray(positions, dtype=float)
    if positions.shape != (model.n_zones,) or not np.all(np.isfinite(positions)):
        raise ModelError(f'positions must be {model.n_zones} finite values (all beams stacked), '
                         f'got shape {positions.shape}')
    return positions


def model_from_dict(cfg: Mapping[str, Any]) -> CdModel:
    """
    Build a :class:`CdModel` from a parsed model file of either kind.

    Parameters
    ----------
    cfg : mapping
        The YAML content (``config/models/paper_machine.yaml`` for a single beam,
        ``config/models/moisture_two_beams.yaml`` for several; :mod:`cd_core.model_file`).

    Raises
    ------
    ModelError
        When a key is unknown (named, with the known keys) or missing, or a value does not make
        a model, naming which.

    """
    return CdModel(*parse_model(cfg))


def load_model(name_or_path: Union[str, Path] = 'paper_machine') -> CdModel:
    """
    Load a model from a YAML path or by the name of a shipped model.

    Parameters
    ----------
    name_or_path : str or pathlib.Path
        A path to a model YAML file, or a name such as ``paper_machine`` or
        ``moisture_two_beams`` looked up in ``models/`` of :func:`config_dirs`.

    Raises
    ------
    ModelError
        When the file is missing or unreadable, or its content is not a model.

    """
    path = find_model_file(name_or_path)
    try:
        return model_from_dict(read_model_file(path))
    except ModelError as err:
        raise ModelError(f'{path}: {err}') from err


def model_units(name: Any, profile: Optional[str] = None,
                actuator: Optional[str] = None) -> Tuple[str, str]:
    """Return (profile, actuator) units: as given, else the named model file's, else generic."""
    units = None
    if name and (profile is None or actuator is None):
        try:
            units = load_model(str(name)).units
        except ModelError:
            pass  # a model this machine does not ship: generic labels
    return (profile or (units.measurement if units else '') or 'profile units',
            actuator or (units.actuator if units else '') or 'actuator units')


def read_vector(path: Union[str, Path], size: int, what: str,
                finite: bool = True) -> np.ndarray:
    """
    Return ``size`` values (a profile or positions) from ``.npy``, ``.yaml`` (a list) or text.

    Text holds one value per line or comma-separated values (``.csv``); ``finite=False``
    lets NaN through (a profile's missing bins).

    Raises
    ------
    ValueError
        When the file cannot be read, holds another number of values or (``finite``) a NaN.

    """
    file = Path(path)
    try:
        if file.suffix == '.npy':
            values = np.load(file, allow_pickle=False)
        elif file.suffix in ('.yaml', '.yml'):
            values = np.asarray(yaml.safe_load(file.read_text()), dtype=float)
        else:
            values = np.loadtxt(file, delimiter=',' if file.suffix == '.csv' else None)
    except (OSError, ValueError, TypeError, yaml.YAMLError) as err:
        raise ValueError(f'cannot read {what} {path}: {err}') from err
    values = np.asarray(values, dtype=float).ravel()
    if values.size != size:
        raise ValueError(f'{what} {path} has {values.size} values, the model needs {size}')
    if finite and not np.all(np.isfinite(values)):
        raise ValueError(f'{what} {path} has values that are not finite')
    return values
