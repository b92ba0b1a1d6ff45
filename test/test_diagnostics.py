"""
ROS 2 diagnostics (issue 14, item 2): every node on ``/diagnostics`` at 1 Hz (diagnostic_updater).

The pure judgements of :mod:`cd_core.health` are checked on hand-made statuses (rates computed
here by hand); the in-process test runs design, svd_controller, plant_sim and the recorder in one
private Context and waits until each one's DiagnosticStatus arrived.
"""

from pathlib import Path

from cd_control.bags.recorder import BagRecorder, RecorderConfig
from cd_control.nodes.cd_monitor import MonitorNode
from cd_control.nodes.record import RecorderNode
from cd_control.nodes.svd_controller import SvdControllerNode
from cd_core import health
from cd_design.node import DesignNode
from cd_plant_sim.node import PlantSimNode
from diagnostic_msgs.msg import DiagnosticArray
import pytest

from ros_harness import RosHarness  # noqa: I100 - the test folder's own helper


def test_plant_rates_and_warnings_from_two_statuses():
    """Steps per second from two statuses 2 s apart; new rejections and held steps warn."""
    before = {'step': 100, 'rejected_setpoints': 1, 'held_steps': 0, 'mode': 'lockstep'}
    now = {'step': 110, 'rejected_setpoints': 1, 'held_steps': 0, 'mode': 'lockstep'}
    quiet = health.plant_health(now, before, 2.0)
    assert quiet.level == health.OK and quiet.values['steps_per_s'] == '5'  # (110 - 100) / 2
    assert quiet.values['state'] == 'active'
    worse = health.plant_health(dict(now, rejected_setpoints=3, held_steps=1,
                                     last_rejection='129 values'), before, 2.0)
    assert worse.level == health.WARN
    assert 'rejected' in worse.message and 'stale input' in worse.message


def test_controller_levels():
    """Running is OK; saturation or a non-robust lambda WARN; stale or no design is ERROR."""
    running = {'state': 'running', 'mu_rs': 0.52, 'saturated': 0, 'samples': 40,
               'rejected_profiles': 0, 'rejected_designs': 0}
    ok = health.controller_health(running, dict(running, samples=30), 0.5)
    assert ok.level == health.OK and ok.values['samples_per_s'] == '20'  # 10 / 0.5 s
    assert ok.values['mu_rs'] == '0.52'
    assert health.controller_health(dict(running, saturated=4), running, 1).level == health.WARN
    nonrobust = health.controller_health(dict(running, mu_rs=1.2), running, 1)
    assert nonrobust.level == health.WARN and '1.200' in nonrobust.message
    stale = health.controller_health(dict(running, state='stale: no profile for 70 s, holding'),
                                     running, 1)
    assert stale.level == health.ERROR and stale.message.startswith('stale')
    assert health.controller_health({'state': 'no design yet'}, None, 0).level == health.ERROR


def test_design_and_recorder_levels():
    """A design that is not robustly stable is ERROR; a recorder write error is ERROR."""
    summary = {'design_hash': 'abc', 'mu_peak': 1.027, 'mu_rs_peak': 0.47, 'published': 1}
    assert health.design_health(summary, None, 0).level == health.OK
    assert health.design_health(dict(summary, mu_rs_peak=1.3), None, 0).level == health.ERROR
    assert health.design_health({'published': 0}, None, 0).level == health.ERROR
    rec = {'open_file': 'bag_0.mcap', 'written': 10, 'lost': 0, 'last_error': ''}
    assert health.recorder_health(rec, None, 0).level == health.OK
    assert health.recorder_health(dict(rec, last_error='disk full'), rec, 1).level == \
        health.ERROR


@pytest.mark.ros
def test_every_node_publishes_on_diagnostics(tmp_path: Path):
    """design, svd_controller, plant_sim, record and cd_monitor each publish a named status."""
    world = RosHarness()
    recorder = BagRecorder(RecorderConfig(tmp_path / 'bag'))
    arrays = world.collect(DiagnosticArray, '/diagnostics', 10)
    wanted = {'design: design', 'svd_controller: control loop', 'plant_sim: simulation',
              'recorder: recorder', 'cd_monitor: performance'}
    try:
        recorder.start()
        world.add(DesignNode(context=world.context))
        controller = world.add(SvdControllerNode(context=world.context))
        world.add(PlantSimNode(context=world.context))
        world.add(RecorderNode(recorder, ['profile'], context=world.context))
        world.add(MonitorNode(context=world.context))
        # Two reports of the controller: the second has its rate and the running state.
        world.spin_until(lambda: wanted <= names(arrays)
                         and sum(1 for s in statuses(arrays)
                                 if s.name == 'svd_controller: control loop') >= 2,
                         timeout_s=30.0)
    finally:
        world.close()
        recorder.close()
    assert controller.diagnostics.published >= 2
    latest = {s.name: s for s in statuses(arrays)}
    for name in wanted:
        status = latest[name]
        assert status.level in (b'\x00', b'\x01', b'\x02') and status.message, name
        assert all(isinstance(kv.value, str) for kv in status.values)
    loop = {kv.key: kv.value for kv in latest['svd_controller: control loop'].values}
    assert {'state', 'mu_rs', 'saturated', 'rejected_profiles', 'samples_per_s'} <= set(loop)
    assert float(loop['mu_rs']) < 1.0  # the mu-optimal PI lambda is robustly stable
    assert latest['plant_sim: simulation'].hardware_id == 'paper_machine'
    monitor = {kv.key: kv.value for kv in latest['cd_monitor: performance'].values}
    assert monitor['state'] == 'monitoring' and int(monitor['profiles']) > 0
    assert all(a.header.stamp.sec > 0 for a in arrays)


def statuses(arrays: list) -> list:
    """Return every DiagnosticStatus of the received arrays, in order."""
    return [status for array in arrays for status in array.status]


def names(arrays: list) -> set:
    """Return the names of every DiagnosticStatus received."""
    return {status.name for status in statuses(arrays)}
