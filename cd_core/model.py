"""
The cross-directional process model: interaction matrix and scalar dynamics.

The model of a sheet or film process is y(s) = p(s) P_CD u(s) (seed eq. 40), with
p(s) = exp(-theta s) / (tau s + 1) (eq. 28) and P_CD = C Lambda_G (eq. 41): C holds each
actuator's spatial response, Lambda_G the actuator gains. Times are in seconds (REP 103).

A model is described by a YAML file (``config/models/*.yaml``); :func:`load_model` takes a path
or the name of a shipped model. Nothing here imports rclpy.
"""

from dataclasses import dataclass, field
import hashlib
from pathlib import Path
from typing import Any, Dict, List, Mapping, Union

from cd_core.model_forms import DampedCosine, ModelUnits, shrinkage_centres
import numpy as np
import yaml

__all__ = ['CdModel', 'ModelError', 'MULTI_BEAM_REFUSAL', 'is_multi_beam', 'load_model',
           'model_from_dict', 'model_search_dirs', 'paper_gain_profile', 'paper_response',
           'read_model_file']

#: Largest distance (lanes) at which the paper's actuator response is non-zero, eq. (43).
PAPER_RESPONSE_REACH = 38


class ModelError(ValueError):
    """A model description that cannot be turned into a model, with the reason."""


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
    near = 1.0 - 0.1322 * k
    tail = np.polyval([-1.3178e-8, 2.1221e-6, -1.4006e-4, 4.8607e-3, -9.4066e-2, 0.97362,
                       -4.3108], k)
    out = np.where(k <= 10.0, near, tail)
    # The integer rule of the model note: k = 11..38 uses the polynomial; between 10 and 11
    # the two pieces are joined linearly so that fractional centres stay continuous.
    between = (k > 10.0) & (k < 11.0)
    if np.any(between):
        c10, c11 = 1.0 - 1.322, np.polyval([-1.3178e-8, 2.1221e-6, -1.4006e-4, 4.8607e-3,
                                            -9.4066e-2, 0.97362, -4.3108], 11.0)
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


@dataclass(frozen=True)
class CdModel:
    """
    A cross-directional process: m sensor lanes, n actuators, FOPDT dynamics.

    Attributes
    ----------
    name : str
        Model name.
    n_lanes, n_actuators : int
        Sizes m and n.
    actuator_centres : numpy.ndarray
        Centre lane of each actuator's response (0-based lanes), shape (n,).
    response_coefficients : numpy.ndarray or None
        Table c_0, c_1, ... (linear interpolation between lanes), or None for eq. (43) or the
        damped cosine.
    gains : numpy.ndarray
        Actuator gains, the diagonal of Lambda_G, shape (n,).
    theta_s, tau_s : float
        Dead time and time constant of p(s), in seconds.
    damped_cosine : DampedCosine or None
        The parametric response (``response: {shape: damped_cosine}``), else None.
    units : ModelUnits
        Units of actuators and measurements, lane width and actuator spacing (optional).

    """

    name: str
    n_lanes: int
    n_actuators: int
    actuator_centres: np.ndarray
    response_coefficients: Union[np.ndarray, None]
    gains: np.ndarray
    theta_s: float
    tau_s: float
    damped_cosine: Union[DampedCosine, None] = None
    units: ModelUnits = ModelUnits()
    _cache: Dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    def response(self, distance_lanes: np.ndarray) -> np.ndarray:
        """Return the spatial response c(k) at distances k (lanes) from a centre."""
        if self.damped_cosine is not None:
            return self.damped_cosine(distance_lanes)
        k = np.abs(np.asarray(distance_lanes, dtype=float))
        if self.response_coefficients is None:
            return paper_response(k)
        table = self.response_coefficients
        return np.asarray(np.interp(k, np.arange(table.size, dtype=float), table, right=0.0))

    def response_matrix(self) -> np.ndarray:
        """Return C of eq. (41)-(42), shape (m, n)."""
        lanes = np.arange(self.n_lanes, dtype=float)
        return self.response(lanes[:, None] - self.actuator_centres[None, :])

    def interaction_matrix(self) -> np.ndarray:
        """
        Return P_CD = C Lambda_G of eq. (41), shape (m, n), computed once and cached.

        The returned array is read-only: a model is a value.
        """
        if 'P' not in self._cache:
            matrix = self.response_matrix() * self.gains[None, :]
            matrix.setflags(write=False)
            self._cache['P'] = matrix
        return np.asarray(self._cache['P'])

    def dynamics(self, s: np.ndarray) -> np.ndarray:
        """Return p(s) = exp(-theta s) / (tau s + 1) of eq. (28), s in rad/s."""
        s = np.asarray(s, dtype=complex)
        return np.exp(-self.theta_s * s) / (self.tau_s * s + 1.0)

    def fingerprint(self) -> str:
        """Return a SHA-256 hex digest of P_CD, theta and tau: two equal models match."""
        digest = hashlib.sha256()
        digest.update(np.ascontiguousarray(self.interaction_matrix()).tobytes())
        digest.update(np.array([self.theta_s, self.tau_s]).tobytes())
        return digest.hexdigest()


def _centres(cfg: Mapping[str, Any], n_actuators: int, n_lanes: int) -> np.ndarray:
    rule = cfg.get('rule', 'uniform')
    if rule == 'uniform':
        spacing = float(cfg.get('spacing_lanes', n_lanes / n_actuators))
        first = float(cfg.get('first_centre_lane', (spacing - 1.0) / 2.0))
        centres = first + spacing * np.arange(n_actuators)
    elif rule == 'list':
        centres = np.asarray(cfg.get('centres', []), dtype=float)
    elif rule == 'shrinkage':
        try:
            centres = shrinkage_centres(cfg, n_actuators, n_lanes)
        except (TypeError, ValueError) as err:
            raise ModelError(f'actuator_centres shrinkage: {err}') from err
    else:
        raise ModelError(f"actuator_centres rule '{rule}' is unknown "
                         '(use uniform, list or shrinkage)')
    if centres.shape != (n_actuators,):
        raise ModelError(f'actuator_centres gives {centres.size} centres for '
                         f'{n_actuators} actuators')
    if not np.all(np.isfinite(centres)) or np.any(np.diff(centres) <= 0):
        raise ModelError('actuator_centres must be finite and strictly increasing')
    return centres


def _gains(cfg: Mapping[str, Any], n_actuators: int) -> np.ndarray:
    shape = cfg.get('shape', 'uniform')
    if shape == 'paper_reconstruction':
        gains = paper_gain_profile(n_actuators)
    elif shape == 'uniform':
        gains = np.full(n_actuators, float(cfg.get('value', 1.0)))
    elif shape == 'list':
        gains = np.asarray(cfg.get('values', []), dtype=float)
    else:
        raise ModelError(f"gain_profile shape '{shape}' is unknown "
                         '(use paper_reconstruction, uniform or list)')
    if gains.shape != (n_actuators,) or not np.all(np.isfinite(gains)):
        raise ModelError(f'gain_profile must give {n_actuators} finite gains')
    return gains


#: Why a single-beam tool refuses a multi-beam model, and what to run instead.
MULTI_BEAM_REFUSAL = ('a multi-beam model (it has beams:) is run by plant_sim, svd_controller '
                      'and mpc_controller (their multi-beam nodes, also as '
                      'beam_svd_controller, beam_mpc_controller; the controller designs the '
                      'stacked problem at start-up, no design run) and read by predict')


def model_from_dict(cfg: Mapping[str, Any]) -> CdModel:
    """
    Build a :class:`CdModel` from a parsed model description.

    Parameters
    ----------
    cfg : mapping
        The YAML content (see ``config/models/paper_machine.yaml`` for every key).

    Raises
    ------
    ModelError
        When a key is missing or a value does not make a model, naming which; for a
        multi-beam description (``beams:``, :mod:`cd_core.beams`), naming the executables
        that run it.

    """
    if 'beams' in cfg:
        raise ModelError(MULTI_BEAM_REFUSAL)
    try:
        n_act = int(cfg['n_actuators'])
        n_lanes = int(cfg['n_lanes'])
        dyn = cfg['dynamics']
        theta, tau = float(dyn['theta_s']), float(dyn['tau_s'])
    except (KeyError, TypeError, ValueError) as err:
        raise ModelError(f'model description lacks or mangles {err}') from err
    if n_act < 1 or n_lanes < 1:
        raise ModelError('n_actuators and n_lanes must be positive')
    if not (np.isfinite(theta) and theta >= 0 and np.isfinite(tau) and tau > 0):
        raise ModelError('dynamics need theta_s >= 0 and tau_s > 0 (seconds)')
    response = cfg.get('response', {}) or {}
    table, parametric = None, None
    if response.get('shape', 'vanantwerp2001') == 'vanantwerp2001':
        pass
    elif response.get('shape') == 'damped_cosine':
        try:
            parametric = DampedCosine.from_dict(response)
        except ValueError as err:
            raise ModelError(str(err)) from err
    elif response.get('shape') == 'table':
        table = np.asarray(response.get('coefficients', []), dtype=float)
        if table.ndim != 1 or table.size < 1 or not np.all(np.isfinite(table)):
            raise ModelError('response table needs a list of finite coefficients c_0, c_1, ...')
    else:
        raise ModelError(f"response shape '{response.get('shape')}' is unknown "
                         '(use vanantwerp2001, damped_cosine or table)')
    try:
        units = ModelUnits.from_dict(cfg.get('units', {}) or {}, cfg.get('geometry', {}) or {})
    except (AttributeError, TypeError, ValueError) as err:
        raise ModelError(f'units/geometry: {err}') from err
    return CdModel(name=str(cfg.get('name', 'unnamed')), n_lanes=n_lanes, n_actuators=n_act,
                   actuator_centres=_centres(cfg.get('actuator_centres', {}) or {}, n_act,
                                             n_lanes),
                   response_coefficients=table,
                   gains=_gains(cfg.get('gain_profile', {}) or {}, n_act),
                   theta_s=theta, tau_s=tau, damped_cosine=parametric, units=units)


def model_search_dirs() -> List[Path]:
    """Return the folders searched for a model given by name, in order."""
    here = Path(__file__).resolve()
    dirs = [here.parent.parent / 'config' / 'models']  # a source checkout
    if len(here.parents) > 4:  # <prefix>/lib/python3.X/site-packages/cd_core/model.py
        dirs.append(here.parents[4] / 'share' / 'cd_control' / 'config' / 'models')
    try:
        from ament_index_python.packages import get_package_share_directory
        dirs.append(Path(get_package_share_directory('cd_control')) / 'config' / 'models')
    except Exception:  # noqa: B902 - not installed through colcon: the source tree is enough
        pass
    return dirs


def read_model_file(path: Path) -> Mapping[str, Any]:
    """Return the mapping of a model YAML file; ModelError when it cannot be read or is none."""
    try:
        cfg = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ModelError(f'cannot read model file {path}: {err}') from err
    if not isinstance(cfg, Mapping):
        raise ModelError(f'model file {path} does not hold a mapping')
    return cfg


def is_multi_beam(name_or_path: Union[str, Path]) -> bool:
    """
    Return whether a model name or file describes a multi-beam model (it has ``beams:``).

    False for anything that cannot be read: the single-beam loader then says why.
    """
    path = Path(name_or_path)
    if not path.is_file():
        found = [d / f'{name_or_path}.yaml' for d in model_search_dirs()
                 if (d / f'{name_or_path}.yaml').is_file()]
        if not found:
            return False
        path = found[0]
    try:
        return 'beams' in read_model_file(path)
    except ModelError:
        return False


def load_model(name_or_path: Union[str, Path] = 'paper_machine') -> CdModel:
    """
    Load a model from a YAML path or by the name of a shipped model.

    Parameters
    ----------
    name_or_path : str or pathlib.Path
        A path to a model YAML file, or a name such as ``paper_machine`` or
        ``film_extruder_50`` looked up in :func:`model_search_dirs`.

    Raises
    ------
    ModelError
        When the file is missing or unreadable, or its content is not a model.

    """
    path = Path(name_or_path)
    if not path.is_file():
        candidates = [d / f'{name_or_path}.yaml' for d in model_search_dirs()]
        found = [c for c in candidates if c.is_file()]
        if not found:
            raise ModelError(f"model '{name_or_path}' is neither a file nor a shipped model "
                             f'(looked in {", ".join(str(d) for d in model_search_dirs())})')
        path = found[0]
    cfg = read_model_file(path)
    if 'beams' in cfg:
        raise ModelError(f'{path}: {MULTI_BEAM_REFUSAL}')
    return model_from_dict(cfg)
