"""
Endpoints without rclpy's event handlers, and the QoS check those did, from the ROS graph.

By default rclpy gives every publisher and subscription event handlers (incompatible QoS,
incompatible type) that log when a peer cannot be matched. Each is a waitable that the executor
visits in Python at every wake-up, before any callback runs: on the 2-core machine here the
controller's 14 cost about 150 us of its profile -> setpoints latency, 10-15 us each
(``bench/bench_controller.py``). :class:`QosWatch` creates a node's endpoints without
them and asks the graph instead, at most every ``period_s`` and off the sample's path (the node
calls :meth:`QosWatch.check` from a timer it has anyway): a peer whose QoS cannot match ours
(``rclpy.qos.qos_check_compatible`` says ERROR) or whose message type differs is logged once,
when found, and listed in :attr:`QosWatch.mismatches` for the node's status and diagnostics.
The peer's own default handler, if it has one, warns on its side as before.
"""

import time
from typing import Any, Callable, Dict, List, NamedTuple

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import qos_check_compatible, QoSCompatibility, QoSProfile

__all__ = ['QOS_CHECK_PERIOD_S', 'QosWatch', 'type_name']

#: Wall seconds between two looks at the graph.
QOS_CHECK_PERIOD_S = 5.0


def type_name(msg_type: Any) -> str:
    """Return the graph's name of a message class, e.g. ``std_msgs/msg/Float64MultiArray``."""
    return f"{msg_type.__module__.split('.')[0]}/msg/{msg_type.__name__}"


class _Endpoint(NamedTuple):
    topic: str
    qos: QoSProfile
    publishes: bool
    type_name: str


class QosWatch:
    """
    Create a node's publishers and subscriptions without event handlers; check their peers.

    Parameters
    ----------
    node : rclpy.node.Node
        The node whose endpoints are created and watched.
    period_s : float
        Wall seconds between two looks at the graph (:meth:`check` returns the last findings
        when called sooner).

    """

    def __init__(self, node: Node, period_s: float = QOS_CHECK_PERIOD_S) -> None:
        self._node, self._period_s = node, period_s
        self._endpoints: List[_Endpoint] = []
        self._last_check = -float('inf')
        #: Peer (topic, role, gid) -> what does not match, from the last look.
        self.found: Dict[str, str] = {}
        self.checks = 0

    @property
    def mismatches(self) -> List[str]:
        """Return what does not match, one text per peer, from the last look at the graph."""
        return sorted(self.found.values())

    def publisher(self, msg_type: Any, topic: str, qos: QoSProfile) -> Any:
        """Create a publisher without event handlers and watch its subscribers."""
        self._endpoints.append(_Endpoint(topic, qos, True, type_name(msg_type)))
        return self._node.create_publisher(
            msg_type, topic, qos,
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))

    def subscription(self, msg_type: Any, topic: str, callback: Callable[[Any], None],
                     qos: QoSProfile) -> Any:
        """Create a subscription without event handlers and watch its publishers."""
        self._endpoints.append(_Endpoint(topic, qos, False, type_name(msg_type)))
        return self._node.create_subscription(
            msg_type, topic, callback, qos,
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))

    def check(self, force: bool = False) -> List[str]:
        """
        Look at the graph (at most every ``period_s`` unless ``force``); return the mismatches.

        A mismatch is a peer on one of our topics whose message type differs from ours, or whose
        QoS and ours cannot match (a best-effort publisher for our reliable subscription, a
        volatile publisher for a transient-local subscriber, ...). New ones are logged.
        """
        now = time.monotonic()
        if not force and now - self._last_check < self._period_s:
            return self.mismatches
        self._last_check = now
        self.checks += 1
        found: Dict[str, str] = {}
        node = self._node
        for endpoint in self._endpoints:
            name = node.resolve_topic_name(endpoint.topic)
            publishers = node.get_publishers_info_by_topic(name)
            subscriptions = node.get_subscriptions_info_by_topic(name)
            ours, peers = ((publishers, subscriptions) if endpoint.publishes
                           else (subscriptions, publishers))
            qos = self._as_the_graph_has_it(endpoint.qos, ours)
            role = 'subscription' if endpoint.publishes else 'publisher'
            for peer in peers:
                problem = _mismatch(endpoint, qos, peer.topic_type, peer.qos_profile)
                if problem:
                    who = f'{peer.node_namespace.rstrip("/")}/{peer.node_name}'
                    # The gid, not the name: a peer's node name can come after its endpoint.
                    key = f'{name} {role} {bytes(peer.endpoint_gid).hex()}'
                    found[key] = f'{name}: {role} of {who} {problem}'
        for key in found.keys() - self.found.keys():
            node.get_logger().warning(f'{found[key]}: no messages pass between us')
        self.found = found
        return self.mismatches

    def _as_the_graph_has_it(self, qos: QoSProfile, ours: List[Any]) -> QoSProfile:
        """Return our endpoint's QoS as the graph reports it (else as we asked for it)."""
        # The graph gives the policies in force (infinite durations, automatic liveliness);
        # ours say 'default'. Compared with the peer's graph QoS, defaults would not match.
        node = self._node
        for info in ours:
            if info.node_name == node.get_name() and info.node_namespace == node.get_namespace():
                return info.qos_profile
        return qos


def _mismatch(endpoint: _Endpoint, qos: QoSProfile, peer_type: str,
              peer_qos: QoSProfile) -> str:
    """Return why a peer cannot talk with an endpoint of QoS ``qos`` ('' when it can)."""
    if peer_type != endpoint.type_name:
        return f'has type {peer_type}, ours is {endpoint.type_name}'
    offered, requested = (qos, peer_qos) if endpoint.publishes else (peer_qos, qos)
    compatibility, reason = qos_check_compatible(offered, requested)
    if compatibility == QoSCompatibility.ERROR:
        return f'has incompatible QoS ({reason.strip()})'
    return ''
