"""
The controller node's profile path (issue 10, item 5): answer at once, setpoints first.

plant_sim publishes a sample's positions before its profile, so svd_controller answers the
profile inside its callback; the setpoints go out before the status and the 2-sigma. A plant
that sends the profile first is still answered, when its positions arrive. In process, calling
the node's callbacks directly (no DDS timing in the way).
"""

from cd_control.nodes.svd_controller import SvdControllerNode
from cd_core.model import load_model
from cd_core.ros import codec
from cd_design.design import compute_design
from cd_design.design_files import save_design
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter

pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def design_dir(tmp_path_factory):
    """Return a folder holding the paper machine's IMC-PI design files."""
    folder = tmp_path_factory.mktemp('design')
    save_design(compute_design(load_model('paper_machine'), {'lambda': 495.6}), folder)
    return str(folder)


@pytest.fixture
def node(design_dir):
    """Yield an svd_controller on the design file whose publishers log what they send."""
    context = rclpy.Context()
    rclpy.init(context=context)
    controller = SvdControllerNode(context=context, parameter_overrides=[
        Parameter('design_file', value=design_dir)])
    controller.sent = []
    for name in ('_pub_setpoints', '_pub_status', '_pub_2sigma'):
        publisher = getattr(controller, name)
        publisher.publish = (lambda msg, key=name, send=publisher.publish:
                             (controller.sent.append(key), send(msg)))
    yield controller
    controller.destroy_node()
    rclpy.try_shutdown(context=context)


def positions(values):
    """Return an actuator_positions message."""
    return codec.to_msg(np.asarray(values, dtype=float), 'actuator')


def profile(k):
    """Return test profile number k, in lbs."""
    return codec.to_msg(0.01 * np.sin(np.arange(650) / 40.0 + k), 'sensor')


def test_positions_first_profile_answered_at_once_setpoints_first(node):
    """Positions then profile: the profile's callback publishes setpoints, then the rest."""
    node._on_positions(positions(np.zeros(130)))
    assert node.sent == []  # nothing to answer yet
    for k in range(3):
        node._on_profile(profile(k))
        assert node.sent == ['_pub_setpoints', '_pub_status', '_pub_2sigma'], k
        node.sent.clear()
        node._on_positions(positions(node.last_step.setpoints))  # the plant followed
        assert node.sent == []
    assert node.re_anchored == 0 and node.state == 'running'


def test_profile_first_waits_for_its_positions(node):
    """Profile then positions: answered when the positions arrive, setpoints first."""
    node._on_positions(positions(np.zeros(130)))
    node._on_profile(profile(0))
    node.sent.clear()
    node._on_profile(profile(1))  # its positions have not come: wait for them
    assert node.sent == ['_pub_2sigma']
    node.sent.clear()
    node._on_positions(positions(node.last_step.setpoints))
    assert node.sent == ['_pub_setpoints', '_pub_status']
    assert node.re_anchored == 0


def test_positions_elsewhere_still_re_anchor(node):
    """Positions that match no recent setpoint (a plant reset) still re-anchor the controller."""
    node._on_positions(positions(np.zeros(130)))
    node._on_profile(profile(0))
    moved = np.full(130, 0.3)
    node._on_positions(positions(moved))  # judged on arrival, before the profile
    node._on_profile(profile(1))
    assert node.re_anchored == 1
    np.testing.assert_allclose(node.last_step.setpoints, moved, rtol=0, atol=1e-12)


def test_design_topics_followed_only_without_a_design_file(design_dir):
    """
    With a design file the node subscribes to no design topic (each costs every wait).

    Clearing ``design_file`` subscribes to the latched topics and takes the design node's
    design from them (lambda 400 s there, 495.6 s in the file: two design hashes); naming a
    file again drops the subscriptions.
    """
    from cd_design.node import DesignNode
    from ros_harness import RosHarness
    world = RosHarness()
    try:
        world.add(DesignNode(context=world.context,
                             parameter_overrides=[Parameter('lambda', value=400.0)]))
        controller = world.add(SvdControllerNode(context=world.context, parameter_overrides=[
            Parameter('design_file', value=design_dir)]))

        def topics():
            return sorted(s.topic_name for s in controller.subscriptions)
        assert topics() == ['/actuator_positions', '/profile']
        file_hash = controller.design.design_hash
        assert controller.set_parameters([Parameter('design_file', value='')])[0].successful
        assert set(topics()) >= {'/design/U', '/design/V', '/design/sigma', '/design/summary'}
        world.spin_until(lambda: controller.design.design_hash != file_hash)
        assert controller.design.summary['lambda_s'] == pytest.approx(400.0, rel=1e-12)
        assert controller.set_parameters([Parameter('design_file',
                                                    value=design_dir)])[0].successful
        assert topics() == ['/actuator_positions', '/profile']
        assert controller.design.design_hash == file_hash
    finally:
        world.close()


def test_float32_products_follow_the_float64_node(design_dir):
    """
    product_precision float32: float32 products, setpoints within 1e-5 of the float64 node's.

    Reference: the same node in float64 on the same profiles; 1e-5 relative is the bound the
    controller benchmark finds for float32 products with binding limits (7.7e-6 at
    10,000 x 1,000, bench/bench_controller.py), over 20 samples here.
    """
    context = rclpy.Context()
    rclpy.init(context=context)
    nodes = []
    try:
        nodes += [SvdControllerNode(context=context, parameter_overrides=[
            Parameter('design_file', value=design_dir),
            Parameter('product_precision', value=precision)])
            for precision in ('float64', 'float32')]
        assert [n.controller._u_product.dtype for n in nodes] == [np.float64, np.float32]
        result = nodes[1].set_parameters([Parameter('product_precision', value='float64')])[0]
        assert not result.successful  # read-only: sizes and precision are structure
        for node in nodes:
            node._on_positions(positions(np.zeros(130)))
        for k in range(20):
            steps = []
            for node in nodes:
                node._on_profile(profile(k))
                steps.append(node.last_step.setpoints)
                node._on_positions(positions(node.last_step.setpoints))
            assert np.all(np.isfinite(steps[1]))
            np.testing.assert_allclose(steps[1], steps[0], rtol=0,
                                       atol=1e-5 * np.max(np.abs(steps[0])))
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
