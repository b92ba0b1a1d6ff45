"""
Model files: finding, reading and parsing both kinds into beams, measurements and pairs.

A single-beam file (``config/models/paper_machine.yaml``: ``n_actuators``, ``n_lanes``,
``actuator_centres``, ``response``, ``gain_profile``, ``dynamics``, optional ``units`` and
``geometry``) is the 1 x 1 case of the multi-beam parse: one beam ``actuators`` (unbounded), one
measurement ``profile`` whose bins are the lanes (``actuator_centres`` is the mapping, its
``*_lane(s)`` keys in bins) and the block C Lambda_G of eq. (41)-(42). A multi-beam file
(``config/models/moisture_two_beams.yaml``) lists ``beams`` (zones, units, limits),
``measurements`` (bins, units, on-sheet range, target, weight) and ``responses``: one entry per
(measurement, beam) with the response, the mapping of the beam's zones onto the measurement's
bins, the gain profile, the edge padding and the dynamics (a ``response: none`` entry may leave
them out: nothing acts through the pair, its theta_s and tau_s are NaN).

Edge padding ``reflect``: the sheet edge mirrors the response, so a zone near the edge also
acts through its image centred at 2 e - c (e the edge, half a bin outside the first or last
on-sheet bin); bins off the sheet get no response. ``none``: the response is cut at the edge.
A key the parser does not know is refused with its name and the known keys. Nothing here
imports rclpy.
"""

from pathlib import Path
from typing import Any, Dict, List, Mapping, Sequence, Tuple, Union

from cd_core.model_forms import (check_keys, ModelError, ModelUnits, paper_gain_profile,
                                 shrinkage_centres, SpatialResponse)
from cd_core.model_parts import Beam, EDGE_PADDINGS, Measurement, Pair
import numpy as np
import yaml

__all__ = ['ModelParts', 'config_dirs', 'find_model_file', 'parse_model',
           'read_model_file', 'response_block']

#: What :func:`parse_model` returns: name, beams, measurements, pairs.
ModelParts = Tuple[str, Tuple[Beam, ...], Tuple[Measurement, ...], Tuple[Pair, ...]]
SINGLE_KEYS = ('name', 'n_actuators', 'n_lanes', 'actuator_centres', 'response', 'gain_profile',
               'dynamics', 'units', 'geometry', 'identified')
MULTI_KEYS = ('name', 'beams', 'measurements', 'responses')
BEAM_KEYS = ('name', 'n_zones', 'units', 'minimum', 'maximum', 'max_move', 'max_bend1',
             'max_bending', 'average_min', 'average_max')
MEASUREMENT_KEYS = ('name', 'n_bins', 'units', 'sheet', 'bin_width_mm', 'target', 'weight')
PAIR_KEYS = ('measurement', 'beam', 'response', 'mapping', 'gain_profile', 'edge_padding',
             'dynamics')
#: Keys of each mapping rule, in bins (a single-beam file's ``*_lane(s)`` keys: its lanes).
MAPPING_RULES = {'uniform': ('spacing_bins', 'first_centre_bin'), 'list': ('centres',),
                 'shrinkage': ('first_centre_bin', 'last_centre_bin', 'bow', 'shrinkage')}
GAIN_SHAPES = {'uniform': ('value',), 'paper_reconstruction': (), 'list': ('values',)}


def config_dirs() -> List[Path]:
    """Return the folders that may hold the package's ``config/``, source tree first."""
    here = Path(__file__).resolve()
    dirs = [here.parents[1] / 'config']  # a source checkout
    if len(here.parents) > 4:  # <prefix>/lib/python3.X/site-packages/cd_core/model_file.py
        dirs.append(here.parents[4] / 'share' / 'cd_control' / 'config')
    try:
        from ament_index_python.packages import get_package_share_directory
        dirs.append(Path(get_package_share_directory('cd_control')) / 'config')
    except Exception:  # noqa: B902 - not installed through colcon: the source tree is enough
        pass
    return dirs


def find_model_file(name_or_path: Union[str, Path]) -> Path:
    """Return the file of a model path or shipped name; ModelError says where it looked."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    folders = [d / 'models' for d in config_dirs()]
    for folder in folders:
        if (folder / f'{name_or_path}.yaml').is_file():
            return folder / f'{name_or_path}.yaml'
    raise ModelError(f"model '{name_or_path}' is neither a file nor a shipped model "
                     f'(looked in {", ".join(str(d) for d in folders)})')


def read_model_file(path: Union[str, Path]) -> Mapping[str, Any]:
    """Return the mapping of a model YAML file; ModelError when it cannot be read or is none."""
    try:
        cfg = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ModelError(f'cannot read model file {path}: {err}') from err
    if not isinstance(cfg, Mapping):
        raise ModelError(f'model file {path} does not hold a mapping')
    return cfg


def has_beams(name_or_path: Union[str, Path]) -> bool:
    """
    Return whether a model file lists ``beams:`` (its nodes then use the per-beam topics).

    False for a file that cannot be read: the loader then says why.
    """
    try:
        return 'beams' in read_model_file(find_model_file(name_or_path))
    except ModelError:
        return False


def _section(cfg: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    value = cfg.get(key) or {}
    if not isinstance(value, Mapping):
        raise ModelError(f'{key} must be a mapping, got {value!r}')
    return value


def _rule_keys(cfg: Mapping[str, Any], key: str, rules: Mapping[str, Sequence[str]],
               where: str) -> str:
    rule = str(cfg.get(key, next(iter(rules))))
    if rule not in rules:
        raise ModelError(f"{where} {key} '{rule}' is unknown (use {', '.join(rules)})")
    check_keys(cfg, (key,) + tuple(rules[rule]), f'{where} ({key} {rule})')
    return rule


def _single_gains(cfg: Mapping[str, Any], n: int) -> np.ndarray:
    shape = _rule_keys(cfg, 'shape', GAIN_SHAPES, 'gain_profile')
    try:
        if shape == 'paper_reconstruction':
            gains = paper_gain_profile(n)
        elif shape == 'uniform':
            gains = np.full(n, float(cfg.get('value', 1.0)))
        else:
            gains = np.asarray(cfg.get('values', []), dtype=float)
    except ModelError:
        raise
    except (TypeError, ValueError) as err:
        raise ModelError(f'gain_profile {shape}: {err}') from err
    if gains.shape != (n,) or not np.all(np.isfinite(gains)):
        raise ModelError(f'gain_profile must give {n} finite gains')
    return gains


def _dynamics(cfg: Mapping[str, Any], where: str, need_theta: bool) -> Tuple[float, float]:
    dyn = _section(cfg, 'dynamics')
    check_keys(dyn, ('theta_s', 'tau_s'), f'{where} dynamics')
    try:
        theta = float(dyn['theta_s'] if need_theta else dyn.get('theta_s', 0.0))
        tau = float(dyn['tau_s'])
    except (KeyError, TypeError, ValueError) as err:
        raise ModelError(f'{where} dynamics lack or mangle {err} (theta_s, tau_s)') from err
    if not (np.isfinite(theta) and theta >= 0 and np.isfinite(tau) and tau > 0):
        raise ModelError(f'{where}: dynamics need theta_s >= 0 and tau_s > 0 (seconds)')
    return theta, tau


def response_block(response: SpatialResponse, centres: np.ndarray, meas: Measurement,
                   padding: str) -> np.ndarray:
    """Return the unit-gain block c(bin - centre) (n_bins x n_zones), padded, zero off sheet."""
    bins = np.arange(meas.n_bins, dtype=float)[:, None]
    block = response(bins - centres[None, :])
    if padding == 'reflect':
        for edge in (meas.first - 0.5, meas.last + 0.5):
            block = block + response(bins - (2.0 * edge - centres)[None, :])
    return np.asarray(np.where(meas.on_sheet[:, None], block, 0.0))


def _single(cfg: Mapping[str, Any]) -> ModelParts:
    """One beam ``actuators`` and one measurement ``profile`` (its lanes are the bins)."""
    check_keys(cfg, SINGLE_KEYS, 'single-beam model file')
    try:
        n_act, n_lanes = int(cfg['n_actuators']), int(cfg['n_lanes'])
    except (KeyError, TypeError, ValueError) as err:
        raise ModelError(f'model description lacks or mangles {err}') from err
    if n_act < 1 or n_lanes < 1:
        raise ModelError('n_actuators and n_lanes must be positive')
    _dynamics(cfg, 'model', need_theta=True)
    units_cfg, geometry = _section(cfg, 'units'), _section(cfg, 'geometry')
    check_keys(units_cfg, ('actuator', 'measurement'), 'units')
    check_keys(geometry, ('lane_width_mm', 'actuator_spacing_mm'), 'geometry')
    try:
        units = ModelUnits.from_dict(units_cfg, geometry)
    except (TypeError, ValueError) as err:
        raise ModelError(f'units/geometry: {err}') from err
    beam = Beam('actuators', n_act, units.actuator, np.full(n_act, -np.inf),
                np.full(n_act, np.inf), np.full(n_act, np.inf), np.inf, np.inf,
                spacing_mm=units.actuator_spacing_mm)
    meas = Measurement('profile', n_lanes, units.measurement, 0, n_lanes - 1, np.zeros(n_lanes),
                       1.0, units.lane_width_mm)
    mapping = {k.replace('_lanes', '_bins').replace('_lane', '_bin'): v
               for k, v in _section(cfg, 'actuator_centres').items()}
    pair = _pair({'measurement': meas.name, 'beam': beam.name, 'dynamics': cfg['dynamics'],
                  'response': {'shape': 'vanantwerp2001', **_section(cfg, 'response')},
                  'mapping': mapping, 'edge_padding': 'none',
                  'gain_profile': _single_gains(_section(cfg, 'gain_profile'), n_act).tolist()},
                 {beam.name: beam}, {meas.name: meas})
    return str(cfg.get('name', 'unnamed')), (beam,), (meas,), (pair,)


def _per_zone(cfg: Mapping[str, Any], key: str, n: int, default: float, where: str) -> np.ndarray:
    value = cfg.get(key, default)
    value = default if value is None else value
    try:
        out = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    except (TypeError, ValueError) as err:
        raise ModelError(f'{where}: {key} must be a number or a list of {n} numbers '
                         f'(one per zone): {err}') from err
    if np.any(np.isnan(out)):
        raise ModelError(f'{where}: {key} has NaN entries')
    return out


def _scalar(cfg: Mapping[str, Any], key: str, default: float, where: str) -> float:
    try:
        return float(default if cfg.get(key) is None else cfg[key])
    except (TypeError, ValueError) as err:
        raise ModelError(f'{where}: {key} must be a number: {err}') from err


def _beam(cfg: Mapping[str, Any], index: int) -> Beam:
    where = f'beam {index + 1}'
    check_keys(cfg, BEAM_KEYS, where)
    try:
        name, n = str(cfg['name']), int(cfg['n_zones'])
    except (KeyError, TypeError, ValueError) as err:
        raise ModelError(f'{where} lacks or mangles {err} (needs name and n_zones)') from err
    where = f"beam '{name}'"
    if n < 1:
        raise ModelError(f'{where}: n_zones must be positive, got {n}')
    low = _per_zone(cfg, 'minimum', n, -np.inf, where)
    high = _per_zone(cfg, 'maximum', n, np.inf, where)
    move = _per_zone(cfg, 'max_move', n, np.inf, where)
    if np.any(low > high):
        raise ModelError(f'{where}: minimum exceeds maximum at zones '
                         f'{np.flatnonzero(low > high)[:5].tolist()}')
    if np.any(move <= 0):
        raise ModelError(f'{where}: max_move must be > 0')
    bends = [_scalar(cfg, k, np.inf, where) for k in ('max_bend1', 'max_bending')]
    if not all(b > 0 for b in bends):
        raise ModelError(f'{where}: max_bend1 and max_bending must be > 0')
    average = [_scalar(cfg, 'average_min', -np.inf, where),
               _scalar(cfg, 'average_max', np.inf, where)]
    if any(np.isnan(average)) or average[0] > average[1]:
        raise ModelError(f'{where}: average_min {average[0]:g} exceeds average_max '
                         f'{average[1]:g}')
    if average[0] > np.mean(high) or average[1] < np.mean(low):
        raise ModelError(f'{where}: the average band [{average[0]:g}, {average[1]:g}] lies '
                         f'outside the mean range [{np.mean(low):g}, {np.mean(high):g}]')
    return Beam(name, n, str(cfg.get('units', '')), low, high, move, *bends, *average)


def _measurement(cfg: Mapping[str, Any], index: int) -> Measurement:
    where = f'measurement {index + 1}'
    check_keys(cfg, MEASUREMENT_KEYS, where)
    try:
        name, n = str(cfg['name']), int(cfg['n_bins'])
        sheet = cfg.get('sheet', [0, n - 1])
        first, last = int(sheet[0]), int(sheet[1])
        weight = float(cfg.get('weight', 1.0))
        width = None if cfg.get('bin_width_mm') is None else float(cfg['bin_width_mm'])
    except (KeyError, TypeError, ValueError, IndexError) as err:
        raise ModelError(f'{where} lacks or mangles {err} (needs name, n_bins; sheet is '
                         '[first, last] 0-based bins)') from err
    where = f"measurement '{name}'"
    if n < 1 or not 0 <= first <= last < n:
        raise ModelError(f'{where}: the sheet [{first}, {last}] must lie inside bins 0..{n - 1}')
    if not (np.isfinite(weight) and weight > 0):
        raise ModelError(f'{where}: weight must be finite and > 0, got {weight}')
    if width is not None and not (np.isfinite(width) and width > 0):
        raise ModelError(f'{where}: bin_width_mm must be a positive length')
    target = _per_zone(cfg, 'target', n, 0.0, where)
    if not np.all(np.isfinite(target)):
        raise ModelError(f'{where}: target must be finite')
    return Measurement(name, n, str(cfg.get('units', '')), first, last, target, weight, width)


def _zone_centres(cfg: Mapping[str, Any], beam: Beam, meas: Measurement, where: str) -> np.ndarray:
    rule = _rule_keys(cfg, 'rule', MAPPING_RULES, f'{where} mapping')
    n, spacing = beam.n_zones, (meas.last - meas.first + 1) / beam.n_zones
    first = meas.first - 0.5 + 0.5 * spacing  # zones spread evenly over the sheet by default
    try:
        if rule == 'uniform':
            spacing = float(cfg.get('spacing_bins', spacing))
            centres = float(cfg.get('first_centre_bin', first)) + spacing * np.arange(n)
        elif rule == 'list':
            centres = np.asarray(cfg.get('centres', []), dtype=float)
        else:
            centres = shrinkage_centres(
                {'first_centre_lane': cfg.get('first_centre_bin', first),
                 'last_centre_lane': cfg.get('last_centre_bin', first + spacing * (n - 1)),
                 'bow': cfg.get('bow', 0.0), 'shrinkage': cfg.get('shrinkage', 0.0)},
                n, meas.n_bins)
    except (TypeError, ValueError) as err:
        raise ModelError(f'{where}: mapping {rule}: {err}') from err
    if centres.shape != (n,) or not np.all(np.isfinite(centres)):
        raise ModelError(f'{where}: the mapping gives {centres.size} centres for {n} zones')
    if np.any(np.diff(centres) <= 0):
        raise ModelError(f'{where}: the mapping gives centres that do not strictly increase')
    off = (centres < meas.first - 0.5) | (centres > meas.last + 0.5)
    if np.any(off):
        raise ModelError(f'{where}: beam mapped off the sheet: zones '
                         f'{np.flatnonzero(off)[:5].tolist()} have centres outside the sheet '
                         f'(bins {meas.first}..{meas.last})')
    return centres


def _pair(cfg: Mapping[str, Any], beams: Mapping[str, Beam],
          measurements: Mapping[str, Measurement]) -> Pair:
    check_keys(cfg, PAIR_KEYS, 'response entry')
    try:
        meas, beam = measurements[cfg['measurement']], beams[cfg['beam']]
    except (KeyError, TypeError) as err:
        raise ModelError(f'response entry {dict(cfg)} names an unknown measurement or beam '
                         f'({err}); known: {sorted(measurements)} and {sorted(beams)}') from err
    where = f'pair {meas.name}/{beam.name}'
    given = cfg.get('response')
    theta, tau = (float('nan'),) * 2 if given == 'none' and 'dynamics' not in cfg else \
        _dynamics(cfg, where, need_theta=False)
    if given is None:
        raise ModelError(f'{where}: missing response (give one, or response: none)')
    if given == 'none':
        return Pair(meas.name, beam.name, np.zeros((meas.n_bins, beam.n_zones)), theta, tau)
    if not isinstance(given, Mapping):
        raise ModelError(f'{where}: response must be a mapping or none')
    response = SpatialResponse.from_dict(given, where, 'damped_cosine')
    centres = _zone_centres(_section(cfg, 'mapping'), beam, meas, where)
    padding = cfg.get('edge_padding', 'reflect')
    if padding not in EDGE_PADDINGS:
        raise ModelError(f"{where}: edge_padding '{padding}' is unknown ({EDGE_PADDINGS})")
    gains = _per_zone(cfg, 'gain_profile', beam.n_zones, 1.0, where)
    block = response_block(response, centres, meas, padding) * gains[None, :]
    if not np.all(np.isfinite(block)):
        raise ModelError(f'{where}: the response is not finite')
    return Pair(meas.name, beam.name, block, theta, tau, response, centres, gains, padding)


def _unique(items: Sequence[Any], kind: str) -> Dict[str, Any]:
    names = [item.name for item in items]
    doubles = sorted({n for n in names if names.count(n) > 1})
    if doubles:
        raise ModelError(f'{kind} names must be unique: {doubles} repeat')
    return {item.name: item for item in items}


def _multi(cfg: Mapping[str, Any]) -> ModelParts:
    check_keys(cfg, MULTI_KEYS, 'multi-beam model file')
    lists: List[List[Any]] = [cfg.get(k) or [] for k in ('beams', 'measurements', 'responses')]
    if not all(isinstance(x, list) and x for x in lists):
        raise ModelError('a multi-beam model needs non-empty lists beams, measurements and '
                         'responses')
    beams = _unique([_beam(c, i) for i, c in enumerate(lists[0])], 'beam')
    measurements = _unique([_measurement(c, i) for i, c in enumerate(lists[1])], 'measurement')
    pairs = [_pair(c, beams, measurements) for c in lists[2]]
    keys = [(p.measurement, p.beam) for p in pairs]
    missing = [f'{m}/{b}' for m in measurements for b in beams if (m, b) not in keys]
    doubles = sorted({f'{m}/{b}' for m, b in keys if keys.count((m, b)) > 1})
    if missing or doubles:
        raise ModelError(f'every (measurement, beam) pair needs exactly one response entry '
                         f'(response: none for no effect): missing {missing}, repeated '
                         f'{doubles}')
    # Stacking order: measurements, then beams, as listed; the pairs in that order too.
    ordered = tuple(pairs[keys.index((m, b))] for m in measurements for b in beams)
    return (str(cfg.get('name', 'unnamed')), tuple(beams.values()),
            tuple(measurements.values()), ordered)


def parse_model(cfg: Mapping[str, Any]) -> ModelParts:
    """
    Return (name, beams, measurements, pairs) of a parsed model file of either kind.

    Raises
    ------
    ModelError
        With the reason: an unknown key (named, with the known ones), zone or bin counts that
        disagree, a beam mapped off the sheet, a missing pair response, unknown names, bad
        limits or dynamics.

    """
    if not isinstance(cfg, Mapping):
        raise ModelError(f'a model description is a mapping, got {type(cfg).__name__}')
    return _multi(cfg) if 'beams' in cfg else _single(cfg)
