"""
Read a rosbag2 bag of a CD control run and compute its figures of merit; no rclpy, no plots.

The bag is read through rosbags' ``AnyReader`` alone (MCAP or sqlite3, from ``record`` or from
``ros2 bag record``), so nothing here depends on how our recorder writes its metadata. Topics
are found by their relative name (``profile``, ``actuator_setpoints``, ``disturbance``,
``design/U``, ``design/V``, ``design/sigma``, ``design/summary``, ``controller/status``) under
one namespace: the one given, or the one of the only ``.../profile`` topic. ``/parameter_events``
is global; with a namespace only events of that namespace's nodes count. Times are seconds
since the bag's first message.

Definitions (the keys of :func:`compute_metrics`'s dict, written as ``metrics.json``):

- ``open_loop_2sigma``, ``final_2sigma``: 2-sigma (:func:`cd_core.metrics.two_sigma`) of
  the first and the last profile; ``two_sigma_over_time``: ``[t_s, 2-sigma]`` per profile.
- ``settling_time_s``: from the first profile to the first sample after which 2-sigma stays
  within ``SETTLING_BAND`` (5 %) of the final 2-sigma.
- ``best_achievable_2sigma``: 2-sigma of (I - U_c U_c^T) d, d the last ``disturbance`` message
  (else the first profile), U_c the columns of the last ``design/U`` whose singular value is
  controlled: sigma_i > max(epsilon, max(m, n) eps sigma_1), the rule of
  :meth:`cd_design.svd.PlantSvd.controlled`; epsilon from ``--epsilon`` or the summary JSON.
- ``max_actuator_excursion``: max |u|; ``max_bending``: max |u_{j-1} - 2 u_j + u_{j+1}| over
  every ``actuator_setpoints`` message.
- ``saturation``: from the ``saturated`` field of the ``controller/status`` JSON (a count, or
  a list of indices or flags).
- ``parameter_changes`` / ``parameter_declared``: ``lambda`` and ``epsilon`` values changed /
  declared in ``/parameter_events``, with node name and time.

Whatever cannot be computed is ``None`` with the reason in ``notes``.
"""

from dataclasses import dataclass, field
import json
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from cd_core.codec import from_msg
from cd_core.metrics import best_achievable, two_sigma
import numpy as np
from rosbags.highlevel import AnyReader

__all__ = ['Analysis', 'BagData', 'BagError', 'Design', 'ParameterChange', 'ROLES',
           'SETTLING_BAND', 'analyze', 'compute_metrics', 'controlled_mask', 'find_topics',
           'max_bending', 'read_bag', 'settling_time']

#: Relative topic name of each role, and the type it must have.
ROLES = {'profile': 'std_msgs/msg/Float64MultiArray',
         'actuator_setpoints': 'std_msgs/msg/Float64MultiArray',
         'disturbance': 'std_msgs/msg/Float64MultiArray',
         'design/U': 'std_msgs/msg/Float64MultiArray',
         'design/V': 'std_msgs/msg/Float64MultiArray',
         'design/sigma': 'std_msgs/msg/Float64MultiArray',
         'design/summary': 'std_msgs/msg/String',
         'controller/status': 'std_msgs/msg/String',
         'parameter_events': 'rcl_interfaces/msg/ParameterEvent'}
#: Settling band, relative to the final 2-sigma.
SETTLING_BAND = 0.05
#: Parameters whose changes are reported.
TUNING = ('lambda', 'epsilon')
_ARRAYS = ('profile', 'actuator_setpoints', 'disturbance')
_VALUE_FIELDS = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
                 5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
                 8: 'double_array_value', 9: 'string_array_value'}


class BagError(Exception):
    """A bag that cannot be analyzed; the message names the bag and the problem."""


@dataclass(frozen=True)
class ParameterChange:
    """One parameter value seen in ``/parameter_events``."""

    t_s: float
    node: str
    name: str
    value: Any


@dataclass
class Design:
    """The last design seen: U (m x r), sigma (r,), V (n x r) if recorded, summary JSON."""

    u: Optional[np.ndarray] = None
    sigma: Optional[np.ndarray] = None
    v: Optional[np.ndarray] = None
    summary: Dict[str, Any] = field(default_factory=dict)


@dataclass
class BagData:
    """The arrays of a run, read from a bag; times in seconds since the bag's start."""

    path: Path
    start_ns: int
    duration_s: float
    topics: Dict[str, str]
    series: Dict[str, Tuple[np.ndarray, np.ndarray]]
    design: Design
    status: List[Tuple[float, Dict[str, Any]]]
    changes: List[ParameterChange]
    declared: List[ParameterChange]
    notes: List[str]

    def times(self, role: str) -> np.ndarray:
        """Return the message times, in seconds, of an array topic (empty if not recorded)."""
        return self.series[role][0] if role in self.series else np.zeros(0)

    def values(self, role: str) -> np.ndarray:
        """Return the stacked values of an array topic, one row per message."""
        return self.series[role][1] if role in self.series else np.zeros((0, 0))


@dataclass
class Analysis:
    """A bag's data, its metrics, and the best achievable profile (None if not computed)."""

    data: BagData
    metrics: Dict[str, Any]
    best_profile: Optional[np.ndarray]
    controlled: Optional[np.ndarray]


def _prefix(namespace: str) -> str:
    return '/' + namespace.strip('/') if namespace.strip('/') else ''


def find_topics(names: Sequence[str], namespace: Optional[str] = None) -> Dict[str, str]:
    """
    Return the bag topic of each role found, by relative name under one namespace.

    Raises
    ------
    BagError
        When several ``profile`` topics match and no namespace chooses one.

    """
    if namespace is None:
        profiles = sorted(n for n in names if n == '/profile' or n.endswith('/profile'))
        if len(profiles) > 1:
            raise BagError(f"several profile topics ({', '.join(profiles)}); choose one "
                           'with --namespace')
        prefix = profiles[0][:-len('/profile')] if profiles else ''
    else:
        prefix = _prefix(namespace)
    found = {}
    for role in ROLES:
        exact = '/parameter_events' if role == 'parameter_events' else f'{prefix}/{role}'
        if exact in names:
            found[role] = exact
    return found


def _value(parameter_value: Any) -> Any:
    attr = _VALUE_FIELDS.get(int(parameter_value.type))
    value = getattr(parameter_value, attr) if attr else None
    return value.tolist() if hasattr(value, 'tolist') else value


def _read(path: Path, namespace: Optional[str]) -> BagData:
    series: Dict[str, List[Tuple[float, np.ndarray]]] = {r: [] for r in _ARRAYS}
    design, status, notes = Design(), [], []
    changes: List[ParameterChange] = []
    declared: List[ParameterChange] = []
    with AnyReader([path]) as reader:
        start = reader.start_time
        duration_s = max(reader.end_time - 1 - start, 0) * 1e-9 if reader.message_count else 0.0
        names = sorted({c.topic for c in reader.connections})
        topics = find_topics(names, namespace)
        if 'profile' not in topics:
            where = f' under {_prefix(namespace) or "/"}' if namespace is not None else ''
            raise BagError(f"{path}: no profile topic{where} (topics: {', '.join(names)})")
        for role, topic in list(topics.items()):
            types = {c.msgtype for c in reader.connections if c.topic == topic}
            if types != {ROLES[role]}:
                if role == 'profile':
                    raise BagError(f'{path}: {topic} has type {types}, not {ROLES[role]}')
                notes.append(f'{topic} ignored: type {types}, not {ROLES[role]}')
                del topics[role]
        by_topic = {t: r for r, t in topics.items()}
        node_prefix = topics['profile'][:-len('profile')]
        wanted = [c for c in reader.connections if c.topic in by_topic]
        skipped: Dict[str, int] = {}
        for conn, t_ns, raw in reader.messages(connections=wanted):
            role = by_topic[conn.topic]
            t_s = (t_ns - start) * 1e-9
            try:
                msg = reader.deserialize(raw, conn.msgtype)
                values = from_msg(msg, what=conn.topic) if ROLES[role].endswith('Array') \
                    else None
            except Exception:  # noqa: B902 - a bad message is counted and skipped, whatever
                skipped[conn.topic] = skipped.get(conn.topic, 0) + 1
                continue
            if role in series:
                series[role].append((t_s, values))
            elif values is not None:
                setattr(design, {'design/U': 'u', 'design/V': 'v'}.get(role, 'sigma'), values)
            elif role in ('design/summary', 'controller/status'):
                try:
                    parsed = json.loads(msg.data)
                except ValueError as err:
                    notes.append(f'{conn.topic} at {t_s:.3f} s is not JSON: {err}')
                    continue
                if role == 'design/summary':
                    design.summary = parsed if isinstance(parsed, dict) else {}
                elif isinstance(parsed, dict):
                    status.append((t_s, parsed))
            elif msg.node.startswith(node_prefix):
                for kind, params in ((changes, msg.changed_parameters),
                                     (declared, msg.new_parameters)):
                    kind.extend(ParameterChange(t_s, msg.node, p.name, _value(p.value))
                                for p in params if p.name.split('.')[-1] in TUNING)
        notes.extend(f'{topic}: skipped {count} message(s) that do not decode'
                     for topic, count in sorted(skipped.items()))
    stacked = {}
    for role, items in series.items():
        if not items:
            continue
        lengths = {v.size for _, v in items}
        if len(lengths) != 1 or any(v.ndim != 1 for _, v in items):
            raise BagError(f'{path}: {topics[role]} messages have different lengths '
                           f'{sorted(lengths)}')
        stacked[role] = (np.array([t for t, _ in items]), np.vstack([v for _, v in items]))
    if 'profile' not in stacked:
        raise BagError(f"{path}: topic {topics['profile']} has no (decodable) messages")
    return BagData(path, start, duration_s, topics, stacked, design, status, changes,
                   declared, notes)


def read_bag(path: Path, namespace: Optional[str] = None) -> BagData:
    """
    Read the run's topics from a bag folder (or a single .mcap/.db3 file).

    Raises
    ------
    BagError
        For a missing path, an empty folder, a folder without metadata.yaml, a file rosbags
        cannot read, messages that do not decode, or a bag without profile messages.

    """
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag')
    if path.is_dir() and not (path / 'metadata.yaml').exists():
        if not any(path.iterdir()):
            raise BagError(f'{path}: empty folder, not a rosbag2 bag')
        raise BagError(f'{path}: no metadata.yaml (an interrupted recording? '
                       f'`record --reindex {path}` rebuilds it)')
    try:
        return _read(path, namespace)
    except BagError:
        raise
    except Exception as err:  # noqa: B902 - a corrupt file makes rosbags raise many kinds
        reason = str(err).replace('\n', ' ') or type(err).__name__
        raise BagError(f'{path}: cannot read the bag: {reason}') from err


def controlled_mask(sigma: np.ndarray, epsilon: float, shape: Tuple[int, int]) -> np.ndarray:
    """Return sigma_i > max(epsilon, max(m, n) eps sigma_1), as PlantSvd.controlled does."""
    sigma = np.asarray(sigma, dtype=float)
    top = float(sigma[0]) if sigma.size else 0.0
    return sigma > max(float(epsilon), max(shape) * np.finfo(float).eps * top)


def settling_time(t_s: np.ndarray, values: np.ndarray,
                  band: float = SETTLING_BAND) -> Optional[float]:
    """Return the time from t_s[0] until values stay within band x |final| of the final one."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return None
    outside = np.flatnonzero(np.abs(values - values[-1]) > band * abs(values[-1]))
    return 0.0 if outside.size == 0 else float(t_s[outside[-1] + 1] - t_s[0])


def max_bending(u: np.ndarray) -> float:
    """Return max |u_{j-1} - 2 u_j + u_{j+1}| over the rows of u (0 for fewer than 3 columns)."""
    u = np.atleast_2d(np.asarray(u, dtype=float))
    if u.shape[1] < 3:
        return 0.0
    return float(np.abs(u[:, :-2] - 2.0 * u[:, 1:-1] + u[:, 2:]).max())


def _saturation(status: List[Tuple[float, Dict[str, Any]]]) -> Optional[Dict[str, Any]]:
    counts = []
    for _, entry in status:
        value = entry.get('saturated')
        if isinstance(value, bool) or isinstance(value, (int, float)):
            counts.append(int(value))
        elif isinstance(value, list):
            flags = all(isinstance(v, bool) for v in value)
            counts.append(int(sum(value)) if flags else len(value))
    if not counts:
        return None
    return {'samples': len(counts), 'samples_saturated': int(np.count_nonzero(counts)),
            'max_saturated': max(counts), 'final_saturated': counts[-1],
            'total_saturated': int(sum(counts))}


def _best(data: BagData, epsilon: Optional[float], info: Dict[str, Any],
          notes: List[str]) -> Tuple[Optional[np.ndarray], Optional[np.ndarray]]:
    design = data.design
    if design.u is None or design.sigma is None:
        notes.append('best achievable 2-sigma skipped: no design/U and design/sigma recorded')
        return None, None
    source = 'option --epsilon'
    if epsilon is None:
        epsilon, source = design.summary.get('epsilon'), 'design/summary'
    if not isinstance(epsilon, (int, float)) or isinstance(epsilon, bool):
        notes.append('best achievable 2-sigma skipped: no epsilon in design/summary '
                     '(give --epsilon)')
        return None, None
    u, sigma = design.u, design.sigma.ravel()
    m = data.values('profile').shape[1]
    if u.ndim != 2 or u.shape != (m, sigma.size):
        notes.append(f'best achievable 2-sigma skipped: design/U is {u.shape}, expected '
                     f'({m}, {sigma.size}) for {m} lanes and {sigma.size} singular values')
        return None, None
    n = design.v.shape[0] if design.v is not None and design.v.ndim == 2 else m
    mask = controlled_mask(sigma, epsilon, (m, n))
    if 'disturbance' in data.series and data.values('disturbance').shape[1] == m:
        d, d_source = data.values('disturbance')[-1], 'last disturbance message'
    else:
        d, d_source = data.values('profile')[0], 'first profile'
    info.update(epsilon=float(epsilon), epsilon_source=source,
                n_controlled=int(mask.sum()), disturbance_source=d_source)
    if source == 'design/summary':
        for change in data.changes:
            if change.name.split('.')[-1] == 'epsilon' and change.value != epsilon:
                notes.append(f'{change.node} set epsilon = {change.value} at {change.t_s:.1f} '
                             f's; best achievable uses {epsilon} (choose with --epsilon)')
    return best_achievable(d, u[:, mask]), mask


def compute_metrics(data: BagData, epsilon: Optional[float] = None
                    ) -> Tuple[Dict[str, Any], Optional[np.ndarray], Optional[np.ndarray]]:
    """
    Return the metrics dict, the best achievable profile and the controlled-mode mask.

    Parameters
    ----------
    data : BagData
        From :func:`read_bag`.
    epsilon : float, optional
        Threshold of the controlled modes; the design summary's by default.

    """
    notes = list(data.notes)
    t, profiles = data.times('profile'), data.values('profile')
    sigmas = np.array([two_sigma(p) for p in profiles])
    info: Dict[str, Any] = {}
    best, mask = _best(data, epsilon, info, notes)
    setpoints = data.values('actuator_setpoints')
    if not setpoints.size:
        notes.append('actuator metrics skipped: no actuator_setpoints recorded')
    saturation = _saturation(data.status)
    if saturation is None:
        notes.append("saturation skipped: no 'saturated' field in controller/status")
    metrics = {
        'bag': str(data.path), 'topics': dict(data.topics), 'start_time_ns': int(data.start_ns),
        'duration_s': data.duration_s, 'n_profiles': int(profiles.shape[0]),
        'n_lanes': int(profiles.shape[1]),
        'open_loop_2sigma': float(sigmas[0]), 'final_2sigma': float(sigmas[-1]),
        'best_achievable_2sigma': None if best is None else two_sigma(best),
        'best_achievable': info,
        'two_sigma_over_time': [[float(a), float(b)] for a, b in zip(t, sigmas)],
        'settling_time_s': settling_time(t, sigmas), 'settling_band': SETTLING_BAND,
        'max_actuator_excursion': float(np.abs(setpoints).max()) if setpoints.size else None,
        'max_bending': max_bending(setpoints) if setpoints.size else None,
        'saturation': saturation,
        'parameter_changes': [vars(c) for c in data.changes],
        'parameter_declared': [vars(c) for c in data.declared],
        'notes': notes}
    return metrics, best, mask


def analyze(path: Path, namespace: Optional[str] = None,
            epsilon: Optional[float] = None) -> Analysis:
    """Read a bag and compute its metrics (see the module docstring); raises BagError."""
    data = read_bag(path, namespace)
    metrics, best, mask = compute_metrics(data, epsilon)
    return Analysis(data, metrics, best, mask)
