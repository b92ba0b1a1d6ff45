"""
The ``record`` executable: node ``recorder``, records topics into a rosbag2 bag.

``record -o DIR topic ...`` records the named topics (relative names resolve in the node's
namespace, so ``--ros-args -r __ns:=/pm1`` records ``/pm1/profile``); ``record -o DIR --all``
records every topic it discovers (hidden ones excepted), including the latched ``design/*``
topics and ``/parameter_events``. The graph is scanned once a second; a topic is subscribed
when it has a publisher, with the QoS its publishers offer (transient_local when all of them
are, so latched design data still arrives after a late start; reliable when all are), and the
publishers' offered QoS profiles go into the bag's metadata. Subscriptions are raw: the CDR
bytes go to storage without deserialization. As with ``ros2 bag record``, volatile messages
published before DDS matched the recorder with their publisher are not received (the first
second or two after it starts); latched ones are.

The bag is written by :class:`cd_control.bags.recorder.BagRecorder` (MCAP by default, ``--storage
sqlite3``); see that module for the file layout, splits (``--max-bag-size``,
``--max-bag-duration``) and how much a SIGKILL can lose (``--flush-interval``, default 1 s,
recovered with ``record --reindex DIR``). ``~/status`` (std_msgs/String, JSON: received,
written, flushed per topic, files, last error) goes out once a second; the counts are printed
at exit. SIGINT and SIGTERM close the bag cleanly and exit 0.
"""

import argparse
from datetime import datetime
import importlib
import json
from pathlib import Path
import sys
from typing import Any, Callable, Dict, List, Optional, Sequence

from cd_control.bags.recorder import BagRecorder, RecorderConfig, RecorderError, STORAGES
from cd_control.bags.reindex import reindex
from cd_control.launch.cli import OneLineParser, parse_program_args
from cd_core.health import recorder_health
from cd_core.ros.diagnostics import NodeDiagnostics
from cd_core.ros.main import spin_node
from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.validate_topic_name import validate_topic_name
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from std_msgs.msg import String

__all__ = ['RecorderNode', 'main', 'offered_qos', 'subscription_qos']

NODE_NAME = 'recorder'
#: Subscription queue depth: a burst of a fast lockstep simulation must not overflow it.
QUEUE_DEPTH = 100
#: Longest period (s) of the timer that flushes and splits the bag when they are due.
TICK_S = 0.1


def _qos_time(duration: Any) -> QosTime:
    nanoseconds = int(duration.nanoseconds)
    return QosTime(nanoseconds // 10 ** 9, nanoseconds % 10 ** 9)


def offered_qos(profile: QoSProfile) -> Qos:
    """Return a publisher's offered rclpy QoS profile as rosbags' Qos, for the metadata."""
    return Qos(QosHistory(int(profile.history)), int(profile.depth),
               QosReliability(int(profile.reliability)), QosDurability(int(profile.durability)),
               _qos_time(profile.deadline), _qos_time(profile.lifespan),
               QosLiveliness(int(profile.liveliness)),
               _qos_time(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


def subscription_qos(offered: Sequence[QoSProfile]) -> QoSProfile:
    """Return a QoS compatible with every publisher: their strongest common guarantees."""
    reliable = bool(offered) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                    for p in offered)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=QUEUE_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE)


def _message_class(msgtype: str) -> Any:
    package, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


class RecorderNode(Node):
    """
    Subscribe to topics as they appear and hand their raw messages to a BagRecorder.

    Parameters
    ----------
    recorder : BagRecorder
        An open recorder; the node does not close it.
    topics : sequence of str, optional
        Topics to record (relative names resolve in the node's namespace); None: all.
    scan_period_s : float
        Period of the graph scan for new topics.
    optional : sequence of str
        Topics recorded when they appear but not waited for (with a list of ``topics``).
    **kwargs
        Passed to ``rclpy.node.Node`` (``context``, ``parameter_overrides``, ...).

    """

    def __init__(self, recorder: BagRecorder, topics: Optional[Sequence[str]] = None,
                 scan_period_s: float = 1.0, optional: Sequence[str] = (),
                 **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.recorder = recorder
        self._status_pub = self.create_publisher(String, '~/status', 10)
        self._own = {self._status_pub.topic_name}
        self._wanted = None if topics is None else {self.resolve_topic_name(t) for t in topics}
        self._optional = {self.resolve_topic_name(t) for t in optional}
        self._recorded: Dict[str, Any] = {}
        self._skipped: Dict[str, str] = {}
        flush_s = recorder.config.flush_interval_s
        # Ticks well inside the flush interval, so a flush is late by at most one tick.
        self.create_timer(min(TICK_S, flush_s / 2.0) if flush_s else TICK_S, recorder.tick)
        self.create_timer(1.0, self.publish_status)
        self.create_timer(scan_period_s, self.scan)
        self.diagnostics = NodeDiagnostics(self, 'recorder', self.status, recorder_health,
                                           hardware_id=str(recorder.config.path))
        self.scan()

    @property
    def recorded_topics(self) -> List[str]:
        """Return the topics subscribed so far."""
        return sorted(self._recorded)

    def _wants(self, name: str) -> bool:
        if name in self._own or name in self._recorded or name in self._skipped:
            return False
        if self._wanted is not None:
            return name in self._wanted or name in self._optional
        return not any(part.startswith('_') for part in name.split('/'))

    def scan(self) -> None:
        """Subscribe to every wanted topic that has publishers now."""
        for name, types in self.get_topic_names_and_types():
            if not self._wants(name):
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if not publishers:
                continue
            if len(types) != 1:
                self._skip(name, f'has several types {types}')
                continue
            try:
                kind = _message_class(types[0])
                self.recorder.add_topic(name, types[0],
                                        [offered_qos(p.qos_profile) for p in publishers])
            except (RecorderError, ImportError, AttributeError, ValueError) as err:
                self._skip(name, str(err))
                continue
            self._recorded[name] = self.create_subscription(
                kind, name, self._writer_of(name),
                subscription_qos([p.qos_profile for p in publishers]), raw=True)
            self.get_logger().info(f'recording {name} ({types[0]})')

    def _skip(self, name: str, reason: str) -> None:
        self._skipped[name] = reason
        self.get_logger().warning(f'not recording {name}: {reason}')

    def _writer_of(self, name: str) -> Callable[[bytes], None]:
        def on_message(data: bytes) -> None:
            self.recorder.write(name, self.get_clock().now().nanoseconds, data)
        return on_message

    def status(self) -> Dict[str, Any]:
        """Return the recorder's status plus the topics waited for and skipped."""
        status = self.recorder.status()
        if self._wanted is not None:
            status['waiting_for'] = sorted(self._wanted - set(self._recorded))
        status['skipped'] = dict(self._skipped)
        return status

    def publish_status(self) -> None:
        """Publish the status JSON on ``~/status``."""
        self._status_pub.publish(String(data=json.dumps(self.status())))


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog='record', description='Record topics into a rosbag2 bag '
                           "(node 'recorder'). ROS arguments follow --ros-args.")
    parser.add_argument('topics', nargs='*', help='topics to record')
    parser.add_argument('-a', '--all', action='store_true', help='record every topic seen')
    parser.add_argument('-o', '--output', type=Path, help='bag folder to create '
                        '(default rosbag2_YYYY_MM_DD-HH_MM_SS)')
    parser.add_argument('-s', '--storage', choices=STORAGES, default='mcap',
                        help='storage format (default mcap)')
    parser.add_argument('-b', '--max-bag-size', type=int, default=0, metavar='BYTES',
                        help='split when a file reaches BYTES (0: never)')
    parser.add_argument('-d', '--max-bag-duration', type=float, default=0.0, metavar='S',
                        help='split every S seconds (0: never)')
    parser.add_argument('--flush-interval', type=float, default=1.0, metavar='S',
                        help='flush to disk every S seconds: what a SIGKILL loses at most '
                        '(default 1; 0: only at splits)')
    parser.add_argument('--reindex', type=Path, metavar='DIR', help='rebuild metadata.yaml '
                        'of a bag from its storage files (after a crash) and exit')
    return parser


def _close(recorder: BagRecorder) -> int:
    """Close the bag and print the counts; return 1 if the bag could not be closed."""
    code = 0
    try:
        recorder.close()
    except RecorderError as err:
        print(f'record: {err}', file=sys.stderr)
        code = 1
    print(f'recorded {recorder.config.path} ({len(recorder.files)} file(s))')
    print(f"{'topic':40s} {'received':>9s} {'written':>9s}")
    for name, counts in sorted(recorder.counts().items()):
        print(f'{name:40s} {counts.received:9d} {counts.written:9d}')
    if recorder.last_error:
        print(f'last error: {recorder.last_error}')
    sys.stdout.flush()
    return code


def main(argv: Optional[List[str]] = None) -> int:
    """
    Run the recorder until SIGINT or SIGTERM, or reindex a bag (``argv`` without the program).

    Returns 0 after a clean shutdown, 1 when the bag cannot be written, 2 for bad arguments.
    """
    full = ['record', *(sys.argv[1:] if argv is None else argv)]
    parser = _parser()
    args = parse_program_args(parser, full[1:])
    if isinstance(args, int):
        return args
    try:
        if args.reindex is not None:
            summary = reindex(args.reindex)
            print(f"reindexed {args.reindex}: {summary['message_count']} messages in "
                  f"{len(summary['files'])} file(s), recovered {summary['recovered'] or 'none'}")
            return 0
        if args.all == bool(args.topics):
            parser.error('give topics to record or --all, not both')
        for topic in args.topics:
            try:
                validate_topic_name(topic)
            except InvalidTopicNameException as err:
                parser.error(str(err).splitlines()[0] + f' {topic!r}')
        output = args.output or Path(datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S'))
        config = RecorderConfig(output, args.storage, args.max_bag_size,
                                args.max_bag_duration, args.flush_interval)
        recorder = BagRecorder(config)
        recorder.start()
    except SystemExit as exit_:
        return int(exit_.code or 0)
    except RecorderError as err:
        print(f'record: {err}', file=sys.stderr)
        return 1 if args.reindex is not None else 2
    try:
        code = spin_node('record', full, lambda: RecorderNode(
            recorder, None if args.all else args.topics))
    finally:
        closed = _close(recorder)  # the bag is closed whatever ended the spin
    return code or closed


if __name__ == '__main__':
    sys.exit(main())
