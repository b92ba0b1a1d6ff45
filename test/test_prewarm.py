"""
The warm-up before each profile (cd_control.svd.prewarm, svd_controller ``prewarm_lead``).

References: the definition (the median of the last intervals, the lead before it), an
invariant (rehearsing changes no number of the controller: a twin that never rehearses gives
the same setpoints bit for bit) and the node's own counters.
"""

import dataclasses
import time

from cd_control.nodes.svd_controller import SvdControllerNode
from cd_control.svd.controller import SvdController
from cd_control.svd.prewarm import ArrivalClock
from cd_core.limits import ActuatorLimits
from cd_core.model import load_model
from cd_core.ros import codec
from cd_design.siso import imc_mode_bank, imc_parameters
from cd_design.svd import plant_svd
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from ros_harness import RosHarness
from std_msgs.msg import Float64MultiArray

BINDING = ActuatorLimits.single(minimum=-10.0, maximum=10.0, max_move=0.5, max_bending=0.2)


def test_the_warm_up_comes_the_lead_before_the_median_interval():
    clock = ArrivalClock(0.003)
    assert clock.warm_up_in(0.0) is None
    clock.arrived(10.0)
    assert clock.warm_up_in(10.0) is None  # one arrival: no interval yet
    for t in (10.05, 10.10, 10.15, 10.30, 10.35):  # one late profile (0.15 s)
        clock.arrived(t)
    assert clock.interval_s == pytest.approx(0.05, abs=1e-12)  # the median ignores it
    assert clock.warm_up_in(10.36) == pytest.approx(10.35 + 0.05 - 0.003 - 10.36, abs=1e-12)
    assert clock.warm_up_in(10.398) is None  # that moment has passed
    clock.rehearsal_s = 0.002  # a warm-up of 2 ms starts 2 ms earlier
    assert clock.warm_up_in(10.36) == pytest.approx(10.35 + 0.05 - 0.005 - 10.36, abs=1e-12)
    clock.rehearsal_s = 0.0
    clock.lead_s = 0.0
    assert clock.warm_up_in(10.36) is None  # off
    clock.lead_s = 0.03
    assert clock.warm_up_in(10.36) is None  # interval <= 2 x lead: nothing to gain


@pytest.mark.parametrize('bending', [5.0, 0.2], ids=['loose', 'bending binds'])
def test_rehearsing_changes_no_number(bending):
    model = load_model('paper_machine')
    svd = plant_svd(model.interaction_matrix())
    params = imc_parameters('pi', 495.6, model.theta_s, model.tau_s)
    limits = dataclasses.replace(BINDING, max_bending=bending)
    pair = [SvdController(svd.u, svd.v, imc_mode_bank(params, svd.sigma, svd.controlled(0.12),
                                                      20.0),
                          svd.controlled(0.12), dataclasses.replace(limits), sigma=svd.sigma)
            for _ in range(2)]
    sim = PlantSimulator(model, SimulatorConfig(noise_std=0.005, seed=4))
    rehearsed, plain = pair
    rehearsed.rehearse()  # before start: nothing to rehearse
    for controller in pair:
        controller.start(sim.actuator_positions)
    for _ in range(60):
        profile = sim.profile()
        rehearsed.rehearse()
        a, b = rehearsed.update(profile), plain.update(profile)
        np.testing.assert_array_equal(a.setpoints, b.setpoints)
        np.testing.assert_array_equal(a.saturated, b.saturated)
        np.testing.assert_array_equal(rehearsed._modes.state, plain._modes.state)
        for field in ('projections', 'failed'):
            assert getattr(rehearsed.limits.stats, field) == getattr(plain.limits.stats, field)
        sim.step(a.setpoints)


@pytest.mark.ros
@pytest.mark.parametrize('lead', [0.003, 0.0], ids=['on', 'off'])
def test_svd_controller_warms_up_before_each_profile(paper_design_folder, lead):
    """
    Profiles 0.1 s apart: from the third on, a warm-up precedes each (none when off).

    The probe sends the next profile once 0.1 s have passed and the node answered the last
    one, and, with a lead, once the warm-up before it came: so each profile from the third
    on is preceded by a warm-up, and the counts are exact, however late a loaded machine
    runs a timer (a missing warm-up fails by the harness's time-out, not by a margin).
    """
    harness = RosHarness()
    try:
        node = harness.add(SvdControllerNode(context=harness.context, parameter_overrides=[
            Parameter('design_file', value=str(paper_design_folder)),
            Parameter('prewarm_lead', value=lead)]))
        probe: Node = harness.probe
        profiles = probe.create_publisher(Float64MultiArray, 'profile', 10)
        positions = probe.create_publisher(Float64MultiArray, 'actuator_positions', 10)
        harness.spin_until(lambda: profiles.get_subscription_count() > 0
                           and positions.get_subscription_count() > 0)
        sent, due = [], [0.0]

        def ready() -> bool:
            warmed_up = lead == 0 or len(sent) < 2 or node.prewarms >= len(sent) - 1
            return time.monotonic() >= due[0] and node.samples >= len(sent) and warmed_up

        def send() -> None:
            if len(sent) >= 10 or not ready():
                return
            due[0] = time.monotonic() + 0.1
            last = node.controller.setpoints if node.controller.started else np.zeros(130)
            positions.publish(codec.to_msg(last, 'actuator'))
            profiles.publish(codec.to_msg(0.01 * np.sin(np.arange(650) / 40.0 + len(sent)),
                                          'sensor'))
            sent.append(len(sent))
        probe.create_timer(0.005, send)
        harness.spin_until(lambda: node.samples >= 10)
        if lead > 0:  # one before each of profiles 3..10; the one before an 11th may follow
            assert 8 <= node.status()['prewarms'] <= 9
        else:
            assert node.status()['prewarms'] == 0
        for bad in (-0.001, float('nan'), 11.0):
            assert not node.set_parameters([Parameter('prewarm_lead', value=bad)])[0].successful
        assert node.arrivals.lead_s == lead
    finally:
        harness.close()
