"""
svd_controller on the coater with the blade's commands delayed: the paths beside the loop.

The coater (config/models/coater_two_dead_times.yaml) at T = 15 s: the controller delays the
blade's commands k_b = 2 samples, the steam box's none (cd_control.svd.dead_time). Each test
checks one claim of that module's docstring on a live plant_sim loop: the stale watchdog, a
design on the design topics, ``--managed``, re-anchoring and a stuck zone. Reference
values are the published vectors and the realized positions themselves (exact up to the
scaling's round trip u -> W_u u -> u, 1e-12) and the delay of 2 samples, from the model file
(blade 30 s, steam box 60 s: (60 - 30) / 15).
"""

from dataclasses import replace
import json

from cd_control.nodes.svd_controller import ManagedSvdControllerNode, SvdControllerNode
from cd_core.model import load_model
from cd_core.ros import codec
from cd_core.ros.qos import DATA_QOS, LATCHED_QOS
from cd_design.design_types import design_hash, read_only
from cd_design.node import summary_message
from cd_design.stacked import model_design
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray, String
from test_dead_time import T_S  # noqa: I100 - test helper
from test_dead_time_nodes import COATER, PERIOD, start_coater_loop

pytestmark = pytest.mark.ros

K_B = 2  # the blade's delay, samples: (60 s - 30 s) / 15 s, from the model file
BLADE = slice(0, 30)  # the blade's zones, first in the stacked vector (the model file)
EXACT = 1e-12  # the scaling's round trip u -> W_u u -> u


def published_setpoints(harness, model):
    """Return a list of the stacked setpoint vectors published, one per complete set."""
    got, parts = [], {}

    def take(name, msg):
        parts[name] = np.array(msg.data)
        if len(parts) == len(model.beams):
            got.append(np.concatenate([parts.pop(b.name) for b in model.beams]))
    for beam in model.beams:
        harness.probe.create_subscription(
            Float64MultiArray, f'actuator_setpoints/{beam.name}',
            lambda msg, name=beam.name: take(name, msg), DATA_QOS)
    return got


class Scanner:
    """A switch on plant_sim's profile publishers: off, the profiles are lost (the scanner)."""

    def __init__(self, plant):
        self.on = True
        for publisher in plant._pub_profile.values():
            publisher.publish = self.gate(publisher.publish)

    def gate(self, publish):
        """Return ``publish`` that publishes only while the switch is on."""
        return lambda msg: publish(msg) if self.on else None


def test_stale_profiles_republish_the_last_published_vector(harness, tmp_path):
    """
    Profiles stop: the watchdog republishes the last published vector, not the newest command.

    The actuators still take setpoints (lockstep plant_sim steps on each) and hold. The line
    does not advance while stale, so on resuming the blade's commands in flight go out in
    order: the one after the held vector, then the command that was newest when the profiles
    stopped; nothing is re-anchored.
    """
    model, _, u0, plant, ctl, realized = start_coater_loop(
        harness, tmp_path, controller=[Parameter('stale_timeout', value=0.2)])
    setpoints = published_setpoints(harness, model)
    scanner = Scanner(plant)
    harness.spin_until(lambda: len(realized) >= 6, timeout_s=60.0)
    scanner.on = False
    harness.spin_until(lambda: ctl.state.startswith('stale'), timeout_s=10.0)
    held = ctl.scaling.actuators(ctl.compensation.commands.last)
    newest = ctl.scaling.actuators(ctl.controller.setpoints)
    assert np.max(np.abs(newest[BLADE] - held[BLADE])) > 0.1  # commands in flight differ
    stale_from, stepped = len(setpoints), len(realized)
    harness.spin_until(lambda: len(setpoints) >= stale_from + 2, timeout_s=10.0)
    for vector in setpoints[stale_from - 1:]:
        np.testing.assert_allclose(vector, held, rtol=0, atol=EXACT)
    scanner.on = True
    resumed = len(realized)
    harness.spin_until(lambda: len(realized) >= resumed + K_B + 4, timeout_s=30.0)
    assert resumed > stepped  # the plant stepped on the republished vectors
    moved = next(j for j in range(stepped, len(realized))
                 if np.max(np.abs(realized[j] - held)) > 1e-6)
    for positions in realized[stepped - 1:moved]:
        np.testing.assert_allclose(positions, held, rtol=0, atol=EXACT)
    assert np.max(np.abs(realized[moved][BLADE] - newest[BLADE])) > 0.1
    np.testing.assert_allclose(realized[moved + 1][BLADE], newest[BLADE], rtol=0, atol=EXACT)
    assert ctl.status()['re_anchored'] == 0 and ctl.state == 'running'


def test_a_design_on_the_topics_with_other_delays_is_refused(harness):
    """
    The design topics as the design node publishes them: other delays refused, own taken.

    The summary's ``details`` carry the delays (an IMC design of the stacked model).
    """
    model = load_model('coater_two_dead_times')
    own = model_design(model, {'sample_time': T_S, 'epsilon': 0.0, 'method': 'imc_pi',
                               'lambda': 200.0})
    other = replace(own, extras={**own.extras, 'beam_delay_samples': read_only(np.zeros(2))})
    object.__setattr__(other, 'design_hash', design_hash(other))
    ctl = harness.add(SvdControllerNode(context=harness.context,
                                        parameter_overrides=[COATER, PERIOD]))
    start = ctl.design.design_hash
    publishers = {name: harness.probe.create_publisher(
        Float64MultiArray, f'design/{name}', LATCHED_QOS) for name in ('U', 'V', 'sigma', 'modes')}
    summary = harness.probe.create_publisher(String, 'design/summary', LATCHED_QOS)

    def publish(design):
        publishers['U'].publish(codec.to_msg(design.u))
        publishers['V'].publish(codec.to_msg(design.v))
        publishers['sigma'].publish(codec.to_msg(design.sigma, ('mode',)))
        publishers['modes'].publish(codec.to_msg(design.modes.to_rows(), ('mode', 'coefficient')))
        summary.publish(summary_message(design, model))
    assert json.loads(summary_message(other, model).data)['details']['beam_delay_samples'] == [
        0.0, 0.0]
    publish(other)
    harness.spin_until(lambda: ctl.design_rejections.count >= 1, timeout_s=10.0)
    reason = ctl.design_rejections.last_reason
    assert 'beam blade 0' in reason and 'beam blade 2' in reason, reason
    assert ctl.design.design_hash == start
    publish(own)
    harness.spin_until(lambda: ctl.design.design_hash == own.design_hash, timeout_s=10.0)
    assert ctl.status()['dead_time_compensation']['beam_delay_samples']['blade'] == K_B


def test_managed_deactivate_holds_at_once_and_activate_restarts_from_the_positions(
        harness, tmp_path):
    """
    --managed: deactivated mid-move the actuators stop at once; activated, they go on from there.

    As for ``enabled``: the blade's commands in flight wait while inactive; activate refills
    the blade's line with the positions (its first two setpoints are where it stopped).
    """
    model, _, u0, plant, ctl, realized = start_coater_loop(harness, tmp_path,
                                                           ManagedSvdControllerNode)
    ctl.trigger_configure()
    ctl.trigger_activate()
    harness.spin_until(lambda: len(realized) >= 8, timeout_s=60.0)
    ctl.trigger_deactivate()
    off = len(realized)
    harness.spin_until(lambda: len(realized) >= off + 4, timeout_s=60.0)
    held = realized[off]  # an answer on its way at the switch is still applied
    assert np.max(np.abs(held - u0)) > 0.1  # it was moving
    for positions in realized[off + 1:]:
        np.testing.assert_allclose(positions, held, rtol=0, atol=EXACT)
    assert ctl.status()['lifecycle'] == 'inactive'
    ctl.trigger_activate()
    on = len(realized)
    harness.spin_until(lambda: len(realized) >= on + K_B + 3, timeout_s=60.0)
    np.testing.assert_allclose(realized[on], held, rtol=0, atol=EXACT)
    np.testing.assert_allclose(realized[on + 1][BLADE], held[BLADE], rtol=0, atol=EXACT)
    # Output first: the anchor goes out once, the blade's line K_B more; then the blade moves.
    assert np.max(np.abs(realized[on + K_B + 2][BLADE] - held[BLADE])) > 1e-3
    assert ctl.status()['re_anchored'] == 0


def test_positions_moved_by_hand_re_anchor_and_refill_the_blade(harness, tmp_path):
    """
    The plant's actuators moved by hand: no published vector matches, the node re-anchors.

    The blade's line is refilled with the moved positions. The controller puts out its
    command before it takes the profile (output first), so its first command after an anchor
    is the anchor: every zone holds one sample, then the steam box moves at once and the blade
    k_b samples later. ``re_anchored`` counts one.
    """
    model, _, u0, plant, ctl, realized = start_coater_loop(harness, tmp_path)
    moved_at, by_hand = 6, np.where(np.arange(model.n_actuators) < 30, 0.5, -2.0)
    step = plant.sim.step
    plant.sim.step = lambda setpoints: step(setpoints + by_hand * (len(realized) == moved_at))
    harness.spin_until(lambda: len(realized) >= moved_at + K_B + 4, timeout_s=60.0)
    moved = realized[moved_at]
    assert np.max(np.abs(moved - realized[moved_at - 1])) > 0.4  # it was moved
    np.testing.assert_allclose(realized[moved_at + 1], moved, rtol=0, atol=EXACT)
    assert np.max(np.abs(realized[moved_at + 2][30:] - moved[30:])) > 1e-3
    for k in range(2, K_B + 2):
        np.testing.assert_allclose(realized[moved_at + k][BLADE], moved[BLADE], rtol=0,
                                   atol=EXACT)
    assert np.max(np.abs(realized[moved_at + K_B + 2][BLADE] - moved[BLADE])) > 1e-3
    assert ctl.status()['re_anchored'] == 1


@pytest.mark.parametrize('zone, delay', [(10, K_B), (40, 0)], ids=['blade', 'steam_box'])
def test_a_stuck_zone_is_found_and_no_stale_command_of_it_goes_out(
        harness, tmp_path, zone, delay):
    """
    A zone sticks: found after ``stuck_samples`` (2) mismatches, taken off, held where it is.

    Each mismatch re-anchors; the first command after an anchor is the anchor (output first)
    and a beam delayed k samples then puts out the positions k more times, so the zone is
    asked to move again only k + 2 samples after a mismatch: the blade (k_b = 2) is found 2
    samples later than the steam box (k = 0). Once off, the zone is set where it is in the
    command and in the line at once: the blade's commands of it in flight never go out, and
    its position is explained (no re-anchoring of the whole line).
    """
    fails, tolerance = 6, 1e-4
    model, _, u0, plant, ctl, realized = start_coater_loop(
        harness, tmp_path, plant=[Parameter('stuck_zones', value=[zone]),
                                  Parameter('faults_from_step', value=fails)],
        controller=[Parameter('auto_off_control', value=True),
                    Parameter('stuck_tolerance', value=tolerance),
                    Parameter('stuck_samples', value=2)])
    asked, step = [], plant.sim.step
    plant.sim.step = lambda setpoints: asked.append(setpoints[zone]) or step(setpoints)
    harness.spin_until(lambda: len(realized) >= fails + delay + 8, timeout_s=60.0)
    stuck_at = realized[fails - 1][zone]  # where it was when it stuck
    np.testing.assert_array_equal([u[zone] for u in realized[fails:]], stuck_at)
    missed = [k for k in range(fails, len(asked)) if abs(asked[k] - stuck_at) > tolerance]
    assert missed == [fails, fails + delay + 2], missed
    off_from = fails + delay + 3
    np.testing.assert_allclose(asked[off_from:], stuck_at, rtol=0, atol=EXACT * abs(stuck_at))
    # Set where it is in the line too, the zone's position matches what went out: only the
    # first mismatch re-anchored (the second took it off first).
    status = ctl.status()
    assert status['off_control'] == [zone] and status['re_anchored'] == 1
    others = np.arange(model.n_actuators) != zone
    assert np.max(np.abs(realized[-1][others] - realized[off_from][others])) > 1e-3  # go on
