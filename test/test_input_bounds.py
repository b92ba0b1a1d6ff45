"""
Finite but absurd inputs (1e308) are refused, not computed with (issue 14, item 5).

The bound is recomputed here from the model by hand (largest absolute row sum of P_CD); the
in-process test sends 1e308 profiles to svd_controller and 1e308 setpoints to plant_sim with
numpy warnings turned into errors, and checks the rejection counters and that the loop runs on.
"""

import math
import warnings

from cd_control.nodes.svd_controller import SvdControllerNode
from cd_core.input_bounds import check_bound, profile_bound, setpoint_bound
from cd_core.limits import ActuatorLimits
from cd_core.model import load_model
from cd_core.ros import codec
from cd_design.node import DesignNode
from cd_plant_sim.node import DATA_QOS, PlantSimNode
import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray, String

from ros_harness import json_of, RosHarness  # noqa: I100 - the test folder's own helper


def test_bounds_from_the_model():
    """Paper machine, unlimited actuators: 10 (row-sum gain x 1000 mils + 1000 lbs)."""
    model = load_model('paper_machine')
    gain = max(sum(abs(x) for x in row) for row in model.interaction_matrix().tolist())
    assert profile_bound(model) == pytest.approx(10 * (gain * 1e3 + 1e3), rel=1e-12)
    assert setpoint_bound() == 1e4
    assert setpoint_bound(ActuatorLimits.single(minimum=-2.0, maximum=0.5)) == 20.0
    assert setpoint_bound(ActuatorLimits.single(minimum=-math.inf, maximum=0.5)) == 1e4
    values = np.array([0.0, np.nan, 5.0])
    assert check_bound(values, 5.0, 'x') is values  # NaN (a missing lane) is not judged here
    with pytest.raises(codec.CodecError, match='1 value.*index 2'):
        check_bound(values, 4.9, 'x')


def test_bounds_of_a_two_beam_model_use_its_zone_limits():
    """moisture_two_beams (0..100 % per zone): 10 (max bin sum_j |G_ij| 100 % + 1000 %)."""
    model = load_model('moisture_two_beams')
    gain = max(sum(abs(x) for x in row) for row in model.interaction_matrix().tolist())
    assert profile_bound(model) == pytest.approx(10 * (gain * 100.0 + 1e3), rel=1e-12)
    assert setpoint_bound(model.limits()) == 1e3


@pytest.mark.parametrize('bound', [5.0, 1e3, 1e200, math.inf])
def test_check_bound_agrees_with_its_definition(bound):
    """
    Refuse exactly when some |value| > bound (NaN passes, Inf is refused), any shape.

    Reference: the definition, value by value in Python; the one-reduction quick accept must
    neither accept a profile with one lane beyond the bound nor refuse one within it.
    """
    rng = np.random.default_rng(3)
    for trial in range(300):
        values = rng.standard_normal(rng.integers(1, 40)) * 10.0 ** rng.uniform(-3, 200)
        for special in rng.choice([np.nan, np.inf, -np.inf, bound, -bound, 0.0],
                                  size=rng.integers(0, 3)):
            values[rng.integers(values.size)] = special
        if trial % 3 == 0 and values.size % 2 == 0:
            values = values.reshape(2, -1)
        beyond = any(abs(v) > bound for v in values.ravel().tolist())  # NaN > b is False
        if beyond:
            with pytest.raises(codec.CodecError, match='beyond the physical bound'):
                check_bound(values, bound, 'x')
        else:
            assert check_bound(values, bound, 'x') is values


@pytest.mark.ros
def test_1e308_is_refused_and_counted_by_controller_and_plant():
    """No overflow warning anywhere; both counters grow; the loop keeps running."""
    world = RosHarness()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('error', RuntimeWarning)
            world.add(DesignNode(context=world.context))
            controller = world.add(SvdControllerNode(context=world.context))
            plant = world.add(PlantSimNode(context=world.context))
            status = world.collect(String, 'controller/status', DATA_QOS)
            world.spin_until(lambda: plant.sim.step_index >= 5)
            huge_profile = world.probe.create_publisher(Float64MultiArray, 'profile', DATA_QOS)
            huge_setpoints = world.probe.create_publisher(Float64MultiArray,
                                                          'actuator_setpoints', DATA_QOS)
            huge_profile.publish(codec.to_msg(np.full(650, 1e308), 'sensor'))
            huge_setpoints.publish(codec.to_msg(np.full(130, 1e308), 'actuator'))
            world.spin_until(lambda: plant.rejected_setpoints >= 1 and bool(status)
                             and json_of(status[-1])['rejected_profiles'] >= 1)
            step = plant.sim.step_index
            world.spin_until(lambda: plant.sim.step_index >= step + 10, timeout_s=60.0)
    finally:
        world.close()
    last = json_of(status[-1])
    assert last['rejected_profiles'] == 1 and plant.rejected_setpoints == 1
    assert 'physical bound' in last['last_rejection']
    assert last['state'] == 'running'
    assert np.all(np.abs(plant.sim.actuator_positions) < 10.0)
    assert controller.samples >= 15
