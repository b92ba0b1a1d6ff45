"""
Endpoints without rclpy's event handlers, and the graph check replacing them.

The module is cd_core.ros.qos_watch.

Reference behaviour: rclpy's own Node.create_publisher/create_subscription, which add event
handler waitables per endpoint, and the DDS matching rules (a best-effort publisher cannot serve
a reliable subscription; a volatile publisher cannot serve a transient-local one).
"""

from typing import List

from cd_core.health import Health, OK, WARN
from cd_core.ros.diagnostics import NodeDiagnostics
from cd_core.ros.qos import DATA_QOS, LATCHED_QOS
from cd_core.ros.qos_watch import QosWatch, type_name
import pytest
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import RosHarness
from std_msgs.msg import Float64MultiArray, String

pytestmark = pytest.mark.ros
BEST_EFFORT = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)


class Warnings:
    """A logger stand-in that keeps the warnings."""

    def __init__(self) -> None:
        self.texts: List[str] = []

    def warning(self, text: str) -> None:
        self.texts.append(text)


@pytest.fixture
def world():
    harness = RosHarness()
    node = harness.add(Node('watched', context=harness.context))
    warnings = Warnings()
    node.get_logger = lambda: warnings
    watch = QosWatch(node)
    yield harness, node, watch, warnings
    harness.close()


def test_type_name_is_the_graphs():
    assert type_name(Float64MultiArray) == 'std_msgs/msg/Float64MultiArray'
    assert type_name(String) == 'std_msgs/msg/String'


def test_watched_endpoints_add_no_waitables(world):
    harness, node, watch, _ = world
    before = len(list(node.waitables))
    watch.subscription(Float64MultiArray, 'profile', lambda msg: None, DATA_QOS)
    watch.publisher(Float64MultiArray, 'actuator_setpoints', DATA_QOS)
    assert len(list(node.waitables)) == before
    # rclpy's defaults, for comparison: event handlers per endpoint.
    node.create_subscription(Float64MultiArray, 'other', lambda msg: None, DATA_QOS)
    assert len(list(node.waitables)) > before


def peers_seen(harness, node, topic: str, publishers: int = 0, subscriptions: int = 0):
    harness.spin_until(lambda: node.count_publishers(topic) >= publishers
                       and node.count_subscribers(topic) >= subscriptions)


def profile_from_scanner(world, qos):
    """Watch a reliable ``profile`` subscription; a node 'scanner' publishes it with ``qos``."""
    harness, node, watch, _ = world
    watch.subscription(Float64MultiArray, 'profile', lambda msg: None, DATA_QOS)
    peer = harness.add(Node('scanner', context=harness.context))
    publisher = peer.create_publisher(Float64MultiArray, 'profile', qos)
    peers_seen(harness, node, '/profile', publishers=1)
    return peer, publisher


def test_a_compatible_peer_is_no_mismatch(world):
    _, _, watch, warnings = world
    profile_from_scanner(world, DATA_QOS)
    assert watch.check(force=True) == []
    assert warnings.texts == []


def test_best_effort_publisher_for_our_reliable_subscription(world):
    _, _, watch, warnings = world
    profile_from_scanner(world, BEST_EFFORT)
    found = watch.check(force=True)
    assert len(found) == 1
    assert found[0].startswith('/profile: publisher of /scanner has incompatible QoS')
    assert 'reliab' in found[0].lower()
    assert len(warnings.texts) == 1 and found[0] in warnings.texts[0]
    # Found again: listed, not logged again.
    assert watch.check(force=True) == found
    assert len(warnings.texts) == 1


def test_transient_local_subscriber_of_our_volatile_publisher(world):
    harness, node, watch, _ = world
    watch.publisher(Float64MultiArray, 'actuator_setpoints', DATA_QOS)
    peer = harness.add(Node('recorder', context=harness.context))
    peer.create_subscription(Float64MultiArray, 'actuator_setpoints', lambda msg: None,
                             LATCHED_QOS)
    peers_seen(harness, node, '/actuator_setpoints', subscriptions=1)
    found = watch.check(force=True)
    assert len(found) == 1
    assert found[0].startswith('/actuator_setpoints: subscription of /recorder has incompatible')
    assert 'volatile publisher and transient local subscription' in found[0].lower()


def test_a_peer_of_another_type(world):
    harness, node, watch, _ = world
    watch.subscription(Float64MultiArray, 'profile', lambda msg: None, DATA_QOS)
    # Another process (context): one DDS participant refuses two types on one topic.
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        peer = Node('wrong', context=context)
        peer.create_publisher(String, 'profile', DATA_QOS)
        harness.spin_until(lambda: [info.node_name for info in
                                    node.get_publishers_info_by_topic('/profile')] == ['wrong'])
        assert watch.check(force=True) == [
            '/profile: publisher of /wrong has type std_msgs/msg/String, '
            'ours is std_msgs/msg/Float64MultiArray']
        peer.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_a_mismatch_gone_is_dropped_and_checks_are_spaced(world):
    harness, node, watch, _ = world
    peer, publisher = profile_from_scanner(world, BEST_EFFORT)
    assert len(watch.check(force=True)) == 1
    checks = watch.checks
    assert len(watch.check()) == 1 and watch.checks == checks  # within period_s: no new look
    peer.destroy_publisher(publisher)
    harness.spin_until(lambda: node.count_publishers('/profile') == 0)
    assert watch.check(force=True) == []


def test_diagnostics_warn_on_a_mismatch(world):
    _, node, watch, _ = world
    diagnostics = NodeDiagnostics(node, 'control loop', lambda: {}, lambda s, p, e: Health(),
                                  watch=watch)
    assert diagnostics.health().level == OK
    profile_from_scanner(world, BEST_EFFORT)
    watch.check(force=True)
    health = diagnostics.health()
    assert health.level == WARN
    assert health.values['qos_mismatches'] == '1'
    assert health.message.startswith('/profile: publisher of /scanner has incompatible QoS')


def test_svd_controller_has_no_event_handlers_and_reports_mismatches(paper_design_folder):
    """svd_controller on a design file: the waitables of a bare Node; status lists mismatches."""
    from cd_control.nodes.svd_controller import SvdControllerNode
    from rclpy.parameter import Parameter

    harness = RosHarness()
    try:
        bare = harness.add(Node('bare', context=harness.context))
        node = harness.add(SvdControllerNode(context=harness.context, parameter_overrides=[
            Parameter('design_file', value=str(paper_design_folder))]))
        assert len(list(node.waitables)) == len(list(bare.waitables))
        assert node.status()['qos_mismatches'] == []
        harness.probe.create_publisher(Float64MultiArray, 'profile', BEST_EFFORT)
        peers_seen(harness, node, '/profile', publishers=1)
        node.qos_watch.check(force=True)
        assert [text.split(' (')[0] for text in node.status()['qos_mismatches']] == [
            '/profile: publisher of /test_probe has incompatible QoS']
    finally:
        harness.close()
