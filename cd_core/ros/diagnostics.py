"""
The one ``/diagnostics`` publisher every node of the package shares, as diagnostic_updater does.

diagnostic_updater is not on PyPI, so this is its small core: once a second (wall time) a
diagnostic_msgs/DiagnosticArray goes to the absolute topic ``/diagnostics`` (so
``ros2 topic echo /diagnostics`` and rqt_robot_monitor see every node, whatever its namespace)
holding one DiagnosticStatus per task with ``name`` = ``'<node name>: <task>'``,
``hardware_id``, ``level`` (a byte: OK, WARN, ERROR), ``message`` and string key-values. The
content comes from a pure function of the node's status (:mod:`cd_core.health`). A node that
creates its endpoints through a :class:`cd_core.ros.qos_watch.QosWatch` passes it: the publisher is
then created through it too, each publication first looks at the graph (at most every
``QOS_CHECK_PERIOD_S``), and a peer that cannot match raises the entry to WARN.
"""

import time
from typing import Any, Callable, Mapping, Optional

from cd_core.health import Health, WARN
from cd_core.ros.qos_watch import QosWatch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import QoSProfile

__all__ = ['DIAGNOSTICS_PERIOD_S', 'DIAGNOSTICS_TOPIC', 'NodeDiagnostics', 'to_status']

DIAGNOSTICS_TOPIC = '/diagnostics'
#: Publishing period (wall s): diagnostic_updater's default of 1 Hz.
DIAGNOSTICS_PERIOD_S = 1.0

#: Returns the node's status dict (what its JSON status topic carries).
StatusSource = Callable[[], Mapping[str, Any]]
#: (status, previous status or None, wall seconds between them) -> Health.
Judge = Callable[[Mapping[str, Any], Optional[Mapping[str, Any]], float], Health]


def to_status(node_name: str, task: str, hardware_id: str, health: Health) -> DiagnosticStatus:
    """Return the DiagnosticStatus of one task, named ``'<node>: <task>'``."""
    return DiagnosticStatus(
        level=bytes([health.level]), name=f'{node_name}: {task}', message=health.message,
        hardware_id=hardware_id,
        values=[KeyValue(key=k, value=v) for k, v in health.values.items()])


class NodeDiagnostics:
    """
    Publish one node's diagnostics on ``/diagnostics`` at 1 Hz.

    Parameters
    ----------
    node : rclpy.node.Node
        The node (its fully qualified name prefixes the entry).
    task : str
        What the entry is about (``'simulation'``, ``'control loop'``, ...).
    source : callable
        Returns the node's current status dict.
    judge : callable
        Turns (status, previous status, elapsed wall s) into a :class:`Health`.
    hardware_id : str
        The machine or model the node drives (diagnostic_updater's ``hardware_id``).
    period_s : float
        Wall seconds between two publications.
    watch : QosWatch, optional
        The node's endpoint watch: creates the publisher, and its mismatches are reported.

    """

    def __init__(self, node: Node, task: str, source: StatusSource, judge: Judge,
                 hardware_id: str = '', period_s: float = DIAGNOSTICS_PERIOD_S,
                 watch: Optional[QosWatch] = None) -> None:
        self._node, self._task, self._source, self._judge = node, task, source, judge
        self.hardware_id = hardware_id
        self._previous: Optional[Mapping[str, Any]] = None
        self._previous_time = time.monotonic()
        self.published = 0
        self._watch = watch
        qos, topic = QoSProfile(depth=10), DIAGNOSTICS_TOPIC
        self._pub = (node.create_publisher(DiagnosticArray, topic, qos) if watch is None
                     else watch.publisher(DiagnosticArray, topic, qos))
        self._timer = node.create_timer(period_s, self.publish)

    def health(self) -> Health:
        """Return the current entry (and remember the status for the next rates)."""
        now = time.monotonic()
        status = dict(self._source())
        health = self._judge(status, self._previous, now - self._previous_time)
        if self._watch is not None:
            mismatches = self._watch.check()
            health.add('qos_mismatches', len(mismatches))
            for text in mismatches:
                health.flag(WARN, text)
        self._previous, self._previous_time = status, now
        return health

    def publish(self) -> None:
        """Publish the DiagnosticArray of this node now."""
        array = DiagnosticArray()
        array.header.stamp = self._node.get_clock().now().to_msg()
        array.status = [to_status(self._node.get_fully_qualified_name().lstrip('/'),
                                  self._task, self.hardware_id, self.health())]
        self._pub.publish(array)
        self.published += 1
