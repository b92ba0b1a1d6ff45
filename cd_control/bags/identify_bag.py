"""
Read an identification experiment from any rosbag2 bag: profiles and actuator inputs.

Read through rosbags' ``AnyReader`` (MCAP or sqlite3, from ``record``, ``bump_test`` or
``ros2 bag record``). Topics by relative name under one namespace (the given one, or that of
the only ``.../profile`` topic): ``profile`` and ``actuator_positions`` or
``actuator_setpoints`` (std_msgs/Float64MultiArray); optional ``plant_sim/status`` and
``bump_test/experiment`` (std_msgs/String, JSON) for the sample time and units. A multi-beam
bag holds ``profile/<measurement>`` and ``actuator_setpoints/<beam>`` (or
``actuator_positions/<beam>``) instead: every measurement on the first one's sampling (the
same number of profiles each), every beam's input held as below. An experiment record that
cannot be decoded is an error with its reason (its dither would be lost).

Inputs are put on the profiles' sampling (see :mod:`cd_identify.data`): the input held over
[t_k, t_{k+1}) is, from ``actuator_positions``, the message nearest to t_{k+1} (the plant sends
the positions it held with the next profile); from ``actuator_setpoints``, the last one
received in [t_k, t_{k+1}) (else the one before). The last profile has no complete interval and
is dropped. ``auto`` takes the setpoints when recorded: their timing is unambiguous (they
answer a profile), while positions arrive beside the next profile and, when a fast lockstep
loop runs in one process, can be received after it. Take ``positions`` when the plant's limits
may have changed the setpoints (bump_test checks its plan against the limits, so its setpoints
are what the actuators did). Nothing here imports rclpy.
"""

from dataclasses import dataclass, field
import json
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from cd_control.bags.reader import BagError, find_topics
from cd_core.ros.codec import from_msg
from cd_identify.data import ExperimentData, IdentifyError
import numpy as np
from rosbags.highlevel import AnyReader

__all__ = ['BagExperiment', 'INPUT_SOURCES', 'read_experiment']

ARRAY = 'std_msgs/msg/Float64MultiArray'
STRING = 'std_msgs/msg/String'
ROLES = {'profile': ARRAY, 'actuator_positions': ARRAY, 'actuator_setpoints': ARRAY,
         'plant_sim/status': STRING, 'bump_test/experiment': STRING}
INPUT_SOURCES = ('auto', 'positions', 'setpoints')


@dataclass
class BagExperiment:
    """
    The experiment read from a bag, where it came from, and what was noticed.

    ``data`` is the single-beam experiment (None for a multi-beam bag); ``profiles`` (per
    measurement, N x bins) and ``inputs`` (per beam, N x zones) are the multi-beam one.
    """

    data: Optional[ExperimentData]
    topics: Dict[str, str]
    input_source: str
    sample_time_source: str
    experiment: Dict[str, Any] = field(default_factory=dict)
    notes: List[str] = field(default_factory=list)
    profiles: Dict[str, np.ndarray] = field(default_factory=dict)
    inputs: Dict[str, np.ndarray] = field(default_factory=dict)
    sample_time_s: float = 0.0


#: Relative names of the multi-beam topics, each followed by /<measurement> or /<beam>.
MULTI_ROLES = ('profile', 'actuator_positions', 'actuator_setpoints')


def _role_type(role: str) -> str:
    return ARRAY if role.split('/')[0] in MULTI_ROLES else ROLES[role]


def _topics(names: List[str], namespace: Optional[str], path: Path) -> Dict[str, str]:
    """Return role -> topic: the single-beam roles, or the multi-beam ones beside them."""
    multi = [n for n in names if any(f'/{r}/' in n for r in MULTI_ROLES)]
    if any(n == '/profile' or n.endswith('/profile') for n in names) or not multi:
        try:
            return find_topics(names, namespace, ROLES)
        except BagError as err:
            raise IdentifyError(f'{path}: {err}') from None
    prefix = '' if namespace is None else '/' + namespace.strip('/')
    if namespace is None:
        prefixes = sorted({n[:n.index('/profile/')] for n in multi if '/profile/' in n})
        if len(prefixes) > 1:
            raise IdentifyError(f'{path}: profile topics under several namespaces '
                                f"({', '.join(p or '/' for p in prefixes)}); choose one with "
                                '--namespace')
        prefix = prefixes[0] if prefixes else ''
    found = {role: f'{prefix}/{role}' for role in ROLES if f'{prefix}/{role}' in names}
    for name in multi:
        rest = name[len(prefix) + 1:] if name.startswith(prefix + '/') else ''
        if rest.split('/')[0] in MULTI_ROLES and rest.count('/') == 1:
            found[rest] = name
    return found


def _series(path: Path, namespace: Optional[str]) -> Tuple[Dict[str, list], Dict[str, str]]:
    """Return the decoded messages per role, as (time ns, value) lists, and the topics."""
    with AnyReader([path]) as reader:
        names = sorted({c.topic for c in reader.connections})
        topics = _topics(names, namespace, path)
        if 'profile' not in topics and not any(r.startswith('profile/') for r in topics):
            raise IdentifyError(f"{path}: no profile topic (topics: {', '.join(names) or '-'})")
        if not any(r.split('/')[0] in MULTI_ROLES[1:] for r in topics):
            raise IdentifyError(f'{path}: neither actuator_positions nor actuator_setpoints '
                                'beside the profiles: no inputs to identify from')
        for role, topic in topics.items():
            types = {c.msgtype for c in reader.connections if c.topic == topic}
            if types != {_role_type(role)}:
                raise IdentifyError(f'{path}: {topic} has type {sorted(types)}, not '
                                    f'{_role_type(role)}')
        by_topic = {t: r for r, t in topics.items()}
        out: Dict[str, list] = {role: [] for role in topics}
        wanted = [c for c in reader.connections if c.topic in by_topic]
        for conn, t_ns, raw in reader.messages(connections=wanted):
            role = by_topic[conn.topic]
            msg = reader.deserialize(raw, conn.msgtype)
            if _role_type(role) == ARRAY:
                try:
                    value = from_msg(msg, what=conn.topic)
                except ValueError as err:
                    raise IdentifyError(f'{path}: {err}') from err
            else:
                try:
                    value = json.loads(msg.data)
                except ValueError as err:
                    if role != 'bump_test/experiment':
                        continue  # a status line is only a hint of the sample time
                    raise IdentifyError(f'{path}: the {conn.topic} record at {t_ns * 1e-9:.3f} '
                                        f's cannot be decoded ({err}); its plan and dither '
                                        'would be lost') from err
            out[role].append((int(t_ns), value))
    return out, topics


def _stack(items: list, what: str, path: Path) -> Tuple[np.ndarray, np.ndarray]:
    sizes = sorted({np.asarray(v).size for _, v in items})
    if len(sizes) != 1:
        raise IdentifyError(f'{path}: {what} messages have different sizes {sizes}')
    return (np.array([t for t, _ in items], dtype=np.int64),
            np.vstack([np.asarray(v, dtype=float).ravel() for _, v in items]))


def _held_inputs(t_profile, t_in, values, source) -> np.ndarray:
    """Return the input held over [t_k, t_{k+1}) for k = 0 .. N-2 (module docstring)."""
    if source == 'positions':
        ends = t_profile[1:]
        right = np.clip(np.searchsorted(t_in, ends), 1, t_in.size - 1)
        left = right - 1
        pick = np.where(np.abs(t_in[right] - ends) < np.abs(t_in[left] - ends), right, left)
        return values[pick]
    last = np.searchsorted(t_in, t_profile[1:], side='left') - 1
    return values[np.clip(last, 0, None)]


def _sample_time(series, t_profile, given: Optional[float]) -> Tuple[float, str]:
    if given is not None:
        return float(given), 'option --sample-time'
    status = [s.get('time_s') for _, s in series.get('plant_sim/status', [])
              if isinstance(s, dict) and isinstance(s.get('time_s'), (int, float))]
    steps = np.diff(np.unique(np.asarray(status, dtype=float)))
    if steps.size:
        return float(np.median(steps)), 'plant_sim/status time_s'
    for _, exp in series.get('bump_test/experiment', []):
        if isinstance(exp, dict) and isinstance(exp.get('sample_time_s'), (int, float)):
            return float(exp['sample_time_s']), 'bump_test/experiment'
    if t_profile.size > 1:
        return float(np.median(np.diff(t_profile))) * 1e-9, 'profile message times'
    raise IdentifyError('cannot tell the sample time: give --sample-time')


def read_experiment(path: Path, namespace: Optional[str] = None, source: str = 'auto',
                    sample_time_s: Optional[float] = None) -> BagExperiment:
    """
    Read profiles and inputs from a bag folder (or one .mcap/.db3 file).

    Raises
    ------
    IdentifyError
        For a missing or unreadable bag, missing topics, wrong types or sizes, NaN or Inf.

    """
    path = Path(path)
    if source not in INPUT_SOURCES:
        raise IdentifyError(f'input source {source!r} is not one of {INPUT_SOURCES}')
    if not path.exists():
        raise IdentifyError(f'{path}: no such bag')
    try:
        series, topics = _series(path, namespace)
    except IdentifyError:
        raise
    except Exception as err:  # noqa: B902 - a corrupt file makes rosbags raise many kinds
        reason = str(err).replace('\n', ' ') or type(err).__name__
        raise IdentifyError(f'{path}: cannot read the bag: {reason}') from err
    experiment = next((e for _, e in series.get('bump_test/experiment', [])
                       if isinstance(e, dict)), {})
    if any(r.startswith('profile/') for r in series):
        return _multi_experiment(series, topics, source, sample_time_s, path, experiment)
    if source == 'auto':
        source = 'setpoints' if series.get('actuator_setpoints') else 'positions'
    role = f'actuator_{source}'
    count = len(series.get(role, []))
    if count < 2:
        raise IdentifyError(f'{path}: {count} {role} message(s), too few')
    if len(series['profile']) < 2:
        raise IdentifyError(f"{path}: {len(series['profile'])} profile message(s)")
    t_profile, profiles = _stack(series['profile'], topics['profile'], path)
    t_in, inputs = _stack(series[role], topics[role], path)
    held = _held_inputs(t_profile, t_in, inputs, source)
    t_s, t_source = _sample_time(series, t_profile, sample_time_s)
    data = ExperimentData(profiles[:-1], held, t_s)
    return BagExperiment(data, topics, source, t_source, experiment, _time_notes(t_s, t_source),
                         sample_time_s=t_s)


def _time_notes(t_s: float, t_source: str) -> List[str]:
    return [] if t_source != 'profile message times' else [
        f'sample time {t_s:g} s taken from the profile message times (no plant_sim/status or '
        'bump_test/experiment recorded); give --sample-time if the bag was not stamped in '
        'process time']


def _multi_experiment(series, topics, source, sample_time_s, path, experiment
                      ) -> BagExperiment:
    """Return the multi-beam experiment: profiles per measurement, inputs per beam."""
    names = sorted(series)
    if source == 'auto':
        source = 'setpoints' if any(r.startswith('actuator_setpoints/') for r in names) else \
            'positions'
    measurements = [r.split('/', 1)[1] for r in names if r.startswith('profile/')]
    beams = [r.split('/', 1)[1] for r in names if r.startswith(f'actuator_{source}/')]
    if not beams:
        raise IdentifyError(f'{path}: no actuator_{source}/<beam> topics beside the profiles')
    stacked = {m: _stack(series[f'profile/{m}'], topics[f'profile/{m}'], path)
               for m in measurements}
    t_profile = stacked[measurements[0]][0]
    counts = {m: t.size for m, (t, _) in stacked.items()}
    if len(set(counts.values())) != 1 or t_profile.size < 2:
        raise IdentifyError(f'{path}: the measurements hold different numbers of profiles '
                            f'{counts} (at least 2, on one sampling)')
    inputs = {}
    for beam in beams:
        role = f'actuator_{source}/{beam}'
        if len(series[role]) < 2:
            raise IdentifyError(f'{path}: {len(series[role])} {role} message(s), too few')
        t_in, values = _stack(series[role], topics[role], path)
        inputs[beam] = _held_inputs(t_profile, t_in, values, source)
    t_s, t_source = _sample_time(series, t_profile, sample_time_s)
    profiles = {m: v[:-1] for m, (_, v) in stacked.items()}
    for values in [*profiles.values(), *inputs.values()]:
        ExperimentData(values, values[:, :1], t_s)  # the same checks: NaN, sizes, too few
    return BagExperiment(None, topics, source, t_source, experiment, _time_notes(t_s, t_source),
                         profiles, inputs, t_s)
