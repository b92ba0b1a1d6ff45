"""The svd_controller node runs the full-order designs from their files (issue 6, item 3)."""

from cd_control.nodes.svd_controller import SvdControllerNode
from cd_core.metrics import best_achievable, two_sigma
from cd_core.model import load_model
from cd_core.ros import codec
from cd_design.design import compute_design
from cd_design.design_files import save_design
from cd_plant_sim.node import DATA_QOS, PlantSimNode
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray, String

from ros_harness import json_of, RosHarness  # noqa: I100 - the test folder's own helper

pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def dk_file(tmp_path_factory):
    """Write the default dk_full_order design (the seed's Pade model) and return its folder."""
    folder = tmp_path_factory.mktemp('dk')
    save_design(compute_design(load_model('paper_machine'), {'method': 'dk_full_order',
                                                             'epsilon': 0.2}), folder)
    return folder


def test_node_runs_a_dk_design_file_and_adopts_its_epsilon(dk_file):
    """A DK design file closes the loop; epsilon comes from the design, lambda is not checked."""
    world = RosHarness()
    try:
        controller = world.add(SvdControllerNode(context=world.context, parameter_overrides=[
            Parameter('design_file', value=str(dk_file))]))
        plant = world.add(PlantSimNode(context=world.context))
        status = world.collect(String, 'controller/status', DATA_QOS)
        setpoints = world.collect(Float64MultiArray, 'actuator_setpoints', DATA_QOS)
        world.spin_until(lambda: plant.sim.step_index >= 185)
        last = json_of(status[-1])
        assert controller.get_parameter('epsilon').value == 0.2
        assert last['state'] == 'running' and last['modes_controlled'] == int(
            np.sum(controller.design.sigma > 0.2))
        assert last['mu_rs'] == pytest.approx(controller.design.summary['sampled']['mu_rs_peak'])
        bound = controller.design.summary['sampled'].get('bound', 'sampled')
        assert last['mu_rs_analysis'] == bound
        design = controller.design
        best = two_sigma(best_achievable(plant.sim.disturbance_profile,
                                         design.u[:, design.sigma > 0.2]))
        assert last['profile_2sigma'] <= 1.01 * best  # 60 simulated min, nominal plant
        u = np.array([codec.from_msg(m, expected_shape=130) for m in setpoints])
        assert np.all(np.isfinite(u))
        # lambda is meaningless for a DK design: a lambda the IMC check would refuse passes.
        result = controller.set_parameters([Parameter('lambda', value=10.0)])[0]
        assert result.successful, result.reason
    finally:
        world.close()
