"""
Read an identification experiment from any rosbag2 bag: profiles and actuator inputs.

Read through rosbags' ``AnyReader`` (MCAP or sqlite3, from ``record``, ``bump_test`` or
``ros2 bag record``). Topics by relative name under one namespace (the given one, or that of
the only ``.../profile`` topic): ``profile`` and ``actuator_positions`` or
``actuator_setpoints`` (std_msgs/Float64MultiArray); optional ``plant_sim/status`` and
``bump_test/experiment`` (std_msgs/String, JSON) for the sample time and units.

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
    """The experiment read from a bag, where it came from, and what was noticed."""

    data: ExperimentData
    topics: Dict[str, str]
    input_source: str
    sample_time_source: str
    experiment: Dict[str, Any] = field(default_factory=dict)
    notes: List[str] = field(default_factory=list)


def _topics(names: List[str], namespace: Optional[str], path: Path) -> Dict[str, str]:
    try:
        return find_topics(names, namespace, ROLES)
    except BagError as err:
        raise IdentifyError(f'{path}: {err}') from None


def _series(path: Path, namespace: Optional[str]) -> Tuple[Dict[str, list], Dict[str, str]]:
    """Return the decoded messages per role, as (time ns, value) lists, and the topics."""
    with AnyReader([path]) as reader:
        names = sorted({c.topic for c in reader.connections})
        topics = _topics(names, namespace, path)
        if 'profile' not in topics:
            raise IdentifyError(f"{path}: no profile topic (topics: {', '.join(names) or '-'})")
        if 'actuator_positions' not in topics and 'actuator_setpoints' not in topics:
            raise IdentifyError(f'{path}: neither actuator_positions nor actuator_setpoints '
                                f"beside {topics['profile']}: no inputs to identify from")
        for role, topic in topics.items():
            types = {c.msgtype for c in reader.connections if c.topic == topic}
            if types != {ROLES[role]}:
                raise IdentifyError(f'{path}: {topic} has type {sorted(types)}, not '
                                    f'{ROLES[role]}')
        by_topic = {t: r for r, t in topics.items()}
        out: Dict[str, list] = {role: [] for role in topics}
        wanted = [c for c in reader.connections if c.topic in by_topic]
        for conn, t_ns, raw in reader.messages(connections=wanted):
            role = by_topic[conn.topic]
            msg = reader.deserialize(raw, conn.msgtype)
            if ROLES[role] == ARRAY:
                try:
                    value = from_msg(msg, what=conn.topic)
                except ValueError as err:
                    raise IdentifyError(f'{path}: {err}') from err
            else:
                try:
                    value = json.loads(msg.data)
                except ValueError:
                    continue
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
    experiment = next((e for _, e in series.get('bump_test/experiment', [])
                       if isinstance(e, dict)), {})
    data = ExperimentData(profiles[:-1], held, t_s)
    notes = [] if t_source != 'profile message times' else [
        f'sample time {t_s:g} s taken from the profile message times (no plant_sim/status or '
        'bump_test/experiment recorded); give --sample-time if the bag was not stamped in '
        'process time']
    return BagExperiment(data, topics, source, t_source, experiment, notes)
