"""
The cd_monitor node in a closed loop: its topics against independent numbers.

design, svd_controller, plant_sim (lockstep, nominal plant, the streak) and cd_monitor in one
private Context. References: the window's CD 2-sigma recomputed here with plain numpy from the
profiles the probe received; the best achievable 0.01045 lbs (derived from the streak formula and
numpy's SVD, reference_values.streak_best_two_sigma); a model mismatch of 0 (the plant is the
design's own model, the disturbance constant, no noise).
"""

from cd_control.nodes.cd_monitor import DATA_QOS, FLOAT_TOPICS, MonitorNode
from cd_control.nodes.svd_controller import SvdControllerNode
from cd_core.ros import codec
from cd_design.node import DesignNode
from cd_plant_sim.node import PlantSimNode
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool, Float64, Float64MultiArray, String

from reference_values import streak_best_two_sigma  # noqa: I100 - test folder helpers
from ros_harness import json_of, RosHarness

pytestmark = pytest.mark.ros
#: The probe keeps every profile (the reference needs the monitor's whole window).
DEEP = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def test_monitor_figures_on_a_closed_loop_run():
    """After 120 samples: every topic published; figures match numpy; mismatch 0; no alarm."""
    world = RosHarness()
    try:
        world.add(DesignNode(context=world.context))
        controller = world.add(SvdControllerNode(context=world.context))
        monitor = world.add(MonitorNode(context=world.context))
        plant = world.add(PlantSimNode(context=world.context, parameter_overrides=[
            Parameter('lockstep_timeout', value=0.0)]))  # waits for setpoints forever
        profiles = world.collect(Float64MultiArray, 'profile', DEEP)
        status = world.collect(String, 'monitor/status', DATA_QOS)
        floats = {name: world.collect(Float64, f'monitor/{name}', DATA_QOS)
                  for name in FLOAT_TOPICS}
        alarms = world.collect(Bool, 'monitor/cusum_alarm', DATA_QOS)
        spectra = world.collect(String, 'monitor/spectrum', DATA_QOS)
        world.spin_until(lambda: plant.sim.step_index >= 120, timeout_s=90.0)
        world.executor.remove_node(controller)  # the lockstep loop stops: let the rest drain
        world.spin_until(lambda: monitor.monitor.profiles >= len(profiles) >= 100
                         and bool(status) and json_of(status[-1])['profiles']
                         == monitor.monitor.profiles, timeout_s=30.0)
    finally:
        world.close()
    last = json_of(status[-1])
    assert last['state'] == 'monitoring'
    silent = [name for name in FLOAT_TOPICS if not floats[name]]
    assert not silent, f'no message on monitor/{silent}'
    scans = np.array([codec.from_msg(m, expected_shape=650) for m in profiles[-30:]])
    assert last['profiles'] == len(profiles)
    cd = scans.mean(axis=0) - scans.mean()
    assert last['cd_2sigma'] == pytest.approx(2 * np.sqrt(np.mean(cd ** 2)), rel=1e-9)
    assert last['md_variance'] == pytest.approx(np.var(scans.mean(axis=1)), rel=1e-9, abs=1e-30)
    assert last['best_achievable_2sigma'] == pytest.approx(streak_best_two_sigma(), rel=0.01)
    assert last['mismatch'] == pytest.approx(0.0, abs=1e-6)
    assert 0 <= last['picketing_index'] < 0.05  # the smooth streak answer, no picket fence
    assert not any(a.data for a in alarms)  # 2-sigma only fell
    spectrum = json_of(spectra[-1])
    assert len(spectrum['power']) == 326 and 0 < spectrum['cutoff'] <= 0.5


def test_monitor_reads_a_design_file(tmp_path):
    """``design_file``: the cut-off of the file's U and epsilon, the same as from the topics."""
    from cd_design.node import offline
    from rclpy.parameter import Parameter
    offline(None, str(tmp_path), [])
    world = RosHarness()
    try:
        node = world.add(MonitorNode(context=world.context, parameter_overrides=[
            Parameter('design_file', value=str(tmp_path))]))
        design = node.monitor.design
    finally:
        world.close()
    assert design is not None and int(design.controlled.sum()) == 118  # README: 118 of 130
    # Recomputed column by column: the highest peak frequency among the controlled columns.
    peaks = []
    for column in design.u[:, design.controlled].T:
        power = np.abs(np.fft.fft(column - column.mean())[:326]) ** 2
        peaks.append(int(np.argmax(power)) / 650)
    assert design.cutoff == pytest.approx(max(peaks), rel=1e-12)
    assert 0.1 <= design.cutoff < 0.2  # about the actuators' Nyquist frequency, 1/(2 x 5 lanes)


def test_monitor_counts_a_nan_profile():
    """A profile with NaN lanes leaves the figures and is counted as skipped and rejected."""
    world = RosHarness()
    try:
        node = world.add(MonitorNode(context=world.context))
        status = world.collect(String, 'monitor/status', DATA_QOS)
        profile = world.probe.create_publisher(Float64MultiArray, 'profile', DATA_QOS)
        bad = np.zeros(650)
        bad[[3, 70]] = np.nan
        world.spin_until(lambda: profile.get_subscription_count() > 0)
        profile.publish(codec.to_msg(bad))
        world.spin_until(lambda: bool(status))
    finally:
        world.close()
    last = json_of(status[-1])
    assert (last['profiles'], last['skipped_profiles'], last['rejected_profiles']) == (0, 1, 1)
    assert node._rejections.last_reason == ('profile: 2 of 650 values NaN/Inf: the figures '
                                            'are not updated')
