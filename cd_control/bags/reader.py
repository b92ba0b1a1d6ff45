"""
Read a rosbag2 bag of a CD control run into arrays (no rclpy): the reading half of ``analyze``.

The bag is read through rosbags' ``AnyReader`` alone (MCAP or sqlite3, from ``record`` or from
``ros2 bag record``), so nothing here depends on how our recorder writes its metadata. Topics
are found by their relative name (the keys of :data:`ROLES`) under one namespace: the one
given, or the one of the only ``.../profile`` topic. ``/parameter_events`` is global; with a
namespace only events of that namespace's nodes count. Times are seconds since the bag's first
message.
"""

from dataclasses import dataclass, field
import json
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from cd_core.ros.codec import from_msg
import numpy as np
from rosbags.highlevel import AnyReader

__all__ = ['BagData', 'BagError', 'Design', 'ParameterChange', 'ROLES', 'find_topics',
           'read_bag']

#: Relative topic name of each role, and the type it must have.
ROLES = {'profile': 'std_msgs/msg/Float64MultiArray',
         'actuator_setpoints': 'std_msgs/msg/Float64MultiArray',
         'disturbance': 'std_msgs/msg/Float64MultiArray',
         'design/U': 'std_msgs/msg/Float64MultiArray',
         'design/V': 'std_msgs/msg/Float64MultiArray',
         'design/sigma': 'std_msgs/msg/Float64MultiArray',
         'design/summary': 'std_msgs/msg/String',
         'controller/status': 'std_msgs/msg/String',
         'actuator_positions': 'std_msgs/msg/Float64MultiArray',
         'plant_sim/status': 'std_msgs/msg/String',
         'plant_sim/true_gain': 'std_msgs/msg/Float64MultiArray',
         'parameter_events': 'rcl_interfaces/msg/ParameterEvent'}
#: Parameters whose changes are reported.
TUNING = ('lambda', 'epsilon')
_ARRAYS = ('profile', 'actuator_setpoints', 'disturbance', 'actuator_positions')
_JSON_ROLES = ('design/summary', 'controller/status', 'plant_sim/status')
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
    plant_status: List[Tuple[float, Dict[str, Any]]] = field(default_factory=list)
    true_gain: Optional[np.ndarray] = None

    def times(self, role: str) -> np.ndarray:
        """Return the message times, in seconds, of an array topic (empty if not recorded)."""
        return self.series[role][0] if role in self.series else np.zeros(0)

    def values(self, role: str) -> np.ndarray:
        """Return the stacked values of an array topic, one row per message."""
        return self.series[role][1] if role in self.series else np.zeros((0, 0))


def _prefix(namespace: str) -> str:
    return '/' + namespace.strip('/') if namespace.strip('/') else ''


def find_topics(names: Sequence[str], namespace: Optional[str] = None,
                roles: Optional[Mapping[str, str]] = None) -> Dict[str, str]:
    """
    Return the bag topic of each role found, by relative name under one namespace.

    ``roles`` (default :data:`ROLES`) names the relative topics to look for; without a
    namespace, the one of the single ``profile`` topic is taken.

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
    for role in ROLES if roles is None else roles:
        exact = '/parameter_events' if role == 'parameter_events' else f'{prefix}/{role}'
        if exact in names:
            found[role] = exact
    return found


def _value(parameter_value: Any) -> Any:
    attr = _VALUE_FIELDS.get(int(parameter_value.type))
    value = getattr(parameter_value, attr) if attr else None
    return value.tolist() if hasattr(value, 'tolist') else value


def _check_types(reader: Any, path: Path, topics: Dict[str, str], notes: List[str]) -> None:
    """Drop the roles whose topic has the wrong type (a wrong profile type is an error)."""
    for role, topic in list(topics.items()):
        types = {c.msgtype for c in reader.connections if c.topic == topic}
        if types != {ROLES[role]}:
            if role == 'profile':
                raise BagError(f'{path}: {topic} has type {types}, not {ROLES[role]}')
            notes.append(f'{topic} ignored: type {types}, not {ROLES[role]}')
            del topics[role]


class _Collector:
    """Sorts the decoded messages of a bag into series, design, statuses and parameters."""

    def __init__(self, node_prefix: str) -> None:
        self.series: Dict[str, List[Tuple[float, np.ndarray]]] = {r: [] for r in _ARRAYS}
        self.design, self.notes = Design(), []
        self.status: List[Tuple[float, Dict[str, Any]]] = []
        self.plant_status: List[Tuple[float, Dict[str, Any]]] = []
        self.true_gain: Optional[np.ndarray] = None
        self.changes: List[ParameterChange] = []
        self.declared: List[ParameterChange] = []
        self._node_prefix = node_prefix

    def take(self, role: str, topic: str, t_s: float, msg: Any, values: Any) -> None:
        """Keep one decoded message of a role."""
        if role in self.series:
            self.series[role].append((t_s, values))
        elif role == 'plant_sim/true_gain':
            self.true_gain = values
        elif values is not None:
            setattr(self.design, {'design/U': 'u', 'design/V': 'v'}.get(role, 'sigma'), values)
        elif role in _JSON_ROLES:
            try:
                parsed = json.loads(msg.data)
            except ValueError as err:
                self.notes.append(f'{topic} at {t_s:.3f} s is not JSON: {err}')
                return
            if role == 'design/summary':
                self.design.summary = parsed if isinstance(parsed, dict) else {}
            elif isinstance(parsed, dict):
                {'controller/status': self.status,
                 'plant_sim/status': self.plant_status}[role].append((t_s, parsed))
        elif msg.node.startswith(self._node_prefix):
            for kind, params in ((self.changes, msg.changed_parameters),
                                 (self.declared, msg.new_parameters)):
                kind.extend(ParameterChange(t_s, msg.node, p.name, _value(p.value))
                            for p in params if p.name.split('.')[-1] in TUNING)


def _stack(path: Path, topics: Dict[str, str],
           series: Dict[str, List[Tuple[float, np.ndarray]]]) -> Dict[str, Tuple]:
    """Return (times, rows) per array role; raise BagError for messages of unequal lengths."""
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
    return stacked


def _read(path: Path, namespace: Optional[str]) -> BagData:
    with AnyReader([path]) as reader:
        start = reader.start_time
        duration_s = max(reader.end_time - 1 - start, 0) * 1e-9 if reader.message_count else 0.0
        names = sorted({c.topic for c in reader.connections})
        topics = find_topics(names, namespace)
        if 'profile' not in topics:
            where = f' under {_prefix(namespace) or "/"}' if namespace is not None else ''
            raise BagError(f"{path}: no profile topic{where} (topics: {', '.join(names)})")
        notes: List[str] = []
        _check_types(reader, path, topics, notes)
        by_topic = {t: r for r, t in topics.items()}
        found = _Collector(topics['profile'][:-len('profile')])
        wanted = [c for c in reader.connections if c.topic in by_topic]
        skipped: Dict[str, int] = {}
        for conn, t_ns, raw in reader.messages(connections=wanted):
            role = by_topic[conn.topic]
            try:
                msg = reader.deserialize(raw, conn.msgtype)
                values = from_msg(msg, what=conn.topic) if ROLES[role].endswith('Array') \
                    else None
            except Exception:  # noqa: B902 - a bad message is counted and skipped, whatever
                skipped[conn.topic] = skipped.get(conn.topic, 0) + 1
                continue
            found.take(role, conn.topic, (t_ns - start) * 1e-9, msg, values)
    notes.extend(found.notes)
    notes.extend(f'{topic}: skipped {count} message(s) that do not decode'
                 for topic, count in sorted(skipped.items()))
    return BagData(path, start, duration_s, topics, _stack(path, topics, found.series),
                   found.design, found.status, found.changes, found.declared, notes,
                   found.plant_status, found.true_gain)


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
