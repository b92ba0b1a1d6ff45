"""
Multi-beam, multi-measurement CD models: several actuator beams acting on several properties.

A model file with ``beams:`` lists per beam its zones, units and limits, per measurement its
bins, units, on-sheet range, target and weight, and per (measurement, beam) pair the response,
the mapping of the beam's zones onto the measurement's bins, the edge padding and the dynamics.
The stacked interaction matrix (issue 15, item 1)

    G = [[G_11 ... G_1B], ..., [G_M1 ... G_MB]],   y = G u + d,

has one block row per measurement (its bins) and one block column per beam (its zones); the
block G_mb is the spatial response of eq. (41)-(42) with the pair's gain. A single-beam file of
today (no ``beams:`` key, see ``config/models/paper_machine.yaml``) is one beam and one
measurement covering all lanes, with the interaction matrix of :mod:`cd_core.model`.

Edge padding ``reflect``: the sheet edge mirrors the response, so a zone near the edge also
acts through its image centred at 2 e - c (e the edge, half a bin outside the first or last
on-sheet bin); bins off the sheet get no response. ``none``: the response is cut at the edge.
The classes are :mod:`cd_core.beam_model` (re-exported here); this module parses the files.
Nothing here imports rclpy.
"""

from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Sequence, Union

from cd_core.beam_model import Beam, BeamModel, Measurement, Pair, zone_positions
from cd_core.model import (load_model, model_from_dict, model_search_dirs, ModelError,
                           paper_response, read_model_file)
from cd_core.model_forms import DampedCosine, shrinkage_centres
import numpy as np

__all__ = ['Beam', 'BeamModel', 'EDGE_PADDINGS', 'Measurement', 'Pair', 'beam_model_from_dict',
           'load_beam_model', 'zone_positions']

EDGE_PADDINGS = ('reflect', 'none')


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


def _beam(cfg: Mapping[str, Any], index: int) -> Beam:
    where = f'beam {index + 1}'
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
    bends = [float(np.inf if cfg.get(k) is None else cfg[k]) for k in ('max_bend1', 'max_bending')]
    if not all(b > 0 for b in bends):
        raise ModelError(f'{where}: max_bend1 and max_bending must be > 0')
    return Beam(name, n, str(cfg.get('units', '')), low, high, move, *bends)


def _measurement(cfg: Mapping[str, Any], index: int) -> Measurement:
    where = f'measurement {index + 1}'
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


def _response_function(cfg: Mapping[str, Any], where: str) -> Callable[[np.ndarray], np.ndarray]:
    shape = cfg.get('shape', 'damped_cosine')
    if shape == 'damped_cosine':
        try:
            return DampedCosine.from_dict(cfg)
        except ValueError as err:
            raise ModelError(f'{where}: {err}') from err
    if shape == 'table':
        table = np.asarray(cfg.get('coefficients', []), dtype=float)
        if table.ndim != 1 or table.size < 1 or not np.all(np.isfinite(table)):
            raise ModelError(f'{where}: response table needs finite coefficients c_0, c_1, ...')
        gain = float(cfg.get('gain', 1.0))
        return lambda x: gain * np.interp(np.abs(x), np.arange(table.size, dtype=float), table,
                                          right=0.0)
    if shape == 'vanantwerp2001':
        gain = float(cfg.get('gain', 1.0))
        return lambda x: gain * paper_response(x)
    raise ModelError(f"{where}: response shape '{shape}' is unknown (use damped_cosine, table, "
                     'vanantwerp2001, or response: none for a beam that does not act on it)')


def _zone_centres(cfg: Mapping[str, Any], beam: Beam, meas: Measurement, where: str) -> np.ndarray:
    n, width = beam.n_zones, meas.last - meas.first + 1
    spacing = width / n
    first = meas.first - 0.5 + 0.5 * spacing  # zones spread evenly over the sheet by default
    rule = cfg.get('rule', 'uniform')
    if rule == 'uniform':
        spacing = float(cfg.get('spacing_bins', spacing))
        centres = float(cfg.get('first_centre_bin', first)) + spacing * np.arange(n)
    elif rule == 'list':
        centres = np.asarray(cfg.get('centres', []), dtype=float)
    elif rule == 'shrinkage':
        rule_cfg = {'first_centre_lane': cfg.get('first_centre_bin', first),
                    'last_centre_lane': cfg.get('last_centre_bin', first + spacing * (n - 1)),
                    'bow': cfg.get('bow', 0.0), 'shrinkage': cfg.get('shrinkage', 0.0)}
        centres = shrinkage_centres(rule_cfg, n, meas.n_bins)
    else:
        raise ModelError(f"{where}: mapping rule '{rule}' is unknown (uniform, list, shrinkage)")
    if centres.shape != (n,) or not np.all(np.isfinite(centres)):
        raise ModelError(f'{where}: the mapping gives {centres.size} centres for {n} zones')
    off = (centres < meas.first - 0.5) | (centres > meas.last + 0.5)
    if np.any(off):
        raise ModelError(f'{where}: beam mapped off the sheet: zones '
                         f'{np.flatnonzero(off)[:5].tolist()} have centres outside the sheet '
                         f'(bins {meas.first}..{meas.last})')
    return centres


def _block(cfg: Mapping[str, Any], beam: Beam, meas: Measurement, where: str) -> np.ndarray:
    response = cfg.get('response')
    if response is None:
        raise ModelError(f'{where}: missing response (give one, or response: none)')
    if response == 'none':
        return np.zeros((meas.n_bins, beam.n_zones))
    if not isinstance(response, Mapping):
        raise ModelError(f'{where}: response must be a mapping or none')
    shape = _response_function(response, where)
    centres = _zone_centres(cfg.get('mapping', {}) or {}, beam, meas, where)
    padding = cfg.get('edge_padding', 'reflect')
    if padding not in EDGE_PADDINGS:
        raise ModelError(f"{where}: edge_padding '{padding}' is unknown ({EDGE_PADDINGS})")
    bins = np.arange(meas.n_bins, dtype=float)[:, None]
    block = shape(bins - centres[None, :])
    if padding == 'reflect':
        for edge in (meas.first - 0.5, meas.last + 0.5):
            block = block + shape(bins - (2.0 * edge - centres)[None, :])
    gains = _per_zone(cfg, 'gain_profile', beam.n_zones, 1.0, where)
    block = np.where(meas.on_sheet[:, None], block, 0.0) * gains[None, :]
    if not np.all(np.isfinite(block)):
        raise ModelError(f'{where}: the response is not finite')
    return np.asarray(block)


def _pair(cfg: Mapping[str, Any], beams: Mapping[str, Beam],
          measurements: Mapping[str, Measurement]) -> Pair:
    try:
        meas, beam = measurements[cfg['measurement']], beams[cfg['beam']]
    except (KeyError, TypeError) as err:
        raise ModelError(f'response entry {dict(cfg)} names an unknown measurement or beam '
                         f'({err}); known: {sorted(measurements)} and {sorted(beams)}') from err
    where = f'pair {meas.name}/{beam.name}'
    dyn = cfg.get('dynamics', {}) or {}
    try:
        theta, tau = float(dyn.get('theta_s', 0.0)), float(dyn['tau_s'])
    except (KeyError, TypeError, ValueError) as err:
        raise ModelError(f'{where}: dynamics lack or mangle {err} (theta_s, tau_s)') from err
    if not (np.isfinite(theta) and theta >= 0 and np.isfinite(tau) and tau > 0):
        raise ModelError(f'{where}: dynamics need theta_s >= 0 and tau_s > 0 (seconds)')
    return Pair(meas.name, beam.name, _block(cfg, beam, meas, where), theta, tau)


def _unique(items: Sequence[Any], kind: str) -> Dict[str, Any]:
    names = [item.name for item in items]
    doubles = sorted({n for n in names if names.count(n) > 1})
    if doubles:
        raise ModelError(f'{kind} names must be unique: {doubles} repeat')
    return {item.name: item for item in items}


def _legacy(cfg: Mapping[str, Any]) -> BeamModel:
    """One beam and one measurement from a single-beam file of :mod:`cd_core.model`."""
    single = model_from_dict(cfg)
    n, m = single.n_actuators, single.n_lanes
    beam = Beam('actuators', n, single.units.actuator, np.full(n, -np.inf), np.full(n, np.inf),
                np.full(n, np.inf), np.inf, np.inf)
    meas = Measurement('profile', m, single.units.measurement, 0, m - 1, np.zeros(m), 1.0,
                       single.units.lane_width_mm)
    pair = Pair(meas.name, beam.name, np.array(single.interaction_matrix()), single.theta_s,
                single.tau_s)
    return BeamModel(single.name, (beam,), (meas,), (pair,))


def beam_model_from_dict(cfg: Mapping[str, Any]) -> BeamModel:
    """
    Build a :class:`BeamModel` from a parsed model file (single-beam files as one beam).

    Raises
    ------
    ModelError
        With the reason: zone or bin counts that disagree, a beam mapped off the sheet, a
        missing pair response, unknown names, bad limits or dynamics.

    """
    if 'beams' not in cfg:
        return _legacy(cfg)
    lists: List[List[Any]] = [cfg.get(k) or [] for k in ('beams', 'measurements', 'responses')]
    if not all(isinstance(x, list) and x for x in lists):
        raise ModelError('a multi-beam model needs non-empty lists beams, measurements and '
                         'responses')
    beams = _unique([_beam(c, i) for i, c in enumerate(lists[0])], 'beam')
    measurements = _unique([_measurement(c, i) for i, c in enumerate(lists[1])], 'measurement')
    pairs = [_pair(c, beams, measurements) for c in lists[2]]
    keys = [(p.measurement, p.beam) for p in pairs]
    wanted = [(m, b) for m in measurements for b in beams]
    missing = [f'{m}/{b}' for m, b in wanted if (m, b) not in keys]
    doubles = sorted({f'{m}/{b}' for m, b in keys if keys.count((m, b)) > 1})
    if missing or doubles:
        raise ModelError(f'every (measurement, beam) pair needs exactly one response entry '
                         f'(response: none for no effect): missing {missing}, repeated '
                         f'{doubles}')
    return BeamModel(str(cfg.get('name', 'unnamed')), tuple(beams.values()),
                     tuple(measurements.values()), tuple(pairs))


def load_beam_model(name_or_path: Union[str, Path]) -> BeamModel:
    """Load a model file (path or shipped name) as a :class:`BeamModel`; ModelError if bad."""
    path = Path(name_or_path)
    if not path.is_file():
        # A shipped name: the single-beam loader knows where they live and says where it looked.
        return _from_shipped(str(name_or_path))
    return beam_model_from_dict(read_model_file(path))


def _from_shipped(name: str) -> BeamModel:
    for folder in model_search_dirs():
        candidate = folder / f'{name}.yaml'
        if candidate.is_file():
            return load_beam_model(candidate)
    load_model(name)  # raises the single-beam loader's message (where it looked)
    raise ModelError(f"model '{name}' not found")
