"""
plant_sim's lockstep timeout on a multi-beam model: a lost setpoint of one beam stalls nothing.

Reference: the contract of plant_sim's ``lockstep_timeout`` (docs/interfaces.md: wall s, 0 =
wait forever, <= 1e9, live; after that long without setpoints the actuators hold and the plant
advances), applied per beam: the beams whose setpoints came move to them (inside the 0..100 %
range and the 20 % move limit of moisture_two_beams, so the limits leave them unchanged: exact
equality), the silent beams keep their positions, ``held_beams`` counts the samples each beam
held and ``held_steps`` the samples advanced without every beam.
"""

import json
import math

from beam_cases import case_model, case_profile  # noqa: I100 - the test folder's helper
from beam_loop import start_beam_plant  # noqa: I100 - the test folder's helper
from cd_core.ros import codec
from cd_core.ros.qos import DATA_QOS
from cd_plant_sim.node import PlantSimNode
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray, String

pytestmark = pytest.mark.ros

ANSWERING, SILENT = 'devronizer', 'hood_dampers'


#: The answering beam's start positions (those start_beam_plant gives the plant).
START = case_profile(case_model('two_beams'))[1][:91]


def answer(k: int) -> np.ndarray:
    """Return the answering beam's setpoints for sample k: new each k, inside every limit."""
    # 1 + 2 k % from the start towards mid-range: inside 0..100 and the 20 % move limit.
    return START + np.where(START < 50.0, 1.0, -1.0) * (1.0 + 2.0 * k)


class StatusWatch:
    """
    The probe's subscription to ``plant_sim/status``: statuses, futures per step, answers.

    With ``publisher``, it answers each sample's status with :func:`answer` of that sample, as
    the answering beam's controller would.
    """

    def __init__(self, harness, publisher=None) -> None:
        self.statuses = []
        self._futures = {}
        self._publisher = publisher
        harness.probe.create_subscription(String, 'plant_sim/status', self._on_status,
                                          DATA_QOS)

    def _on_status(self, msg: String) -> None:
        status = json.loads(msg.data)
        self.statuses.append(status)
        if self._publisher is not None:
            self._publisher.publish(codec.to_msg(answer(status['step']), 'actuator'))
        future = self._futures.get(status['step'])
        if future is not None and not future.done():
            future.set_result(status)

    def step(self, k: int) -> Future:
        """Return a future completed by the status of sample k (its dict)."""
        return self._futures.setdefault(k, Future())


def wired_plant(harness, tmp_path, timeout_s: float, answering: bool):
    """
    Start plant_sim with a timeout and a setpoint publisher of one beam only.

    Returns (model, u0, plant, publisher, watch); the plant has published sample 0, and the
    publisher and the status subscription were matched before it did (no status is missed).
    """
    model, _, u0, plant = start_beam_plant(
        harness, tmp_path, 'two_beams', Parameter('lockstep_timeout', value=timeout_s))
    publisher = harness.probe.create_publisher(Float64MultiArray,
                                               f'actuator_setpoints/{ANSWERING}', DATA_QOS)
    watch = StatusWatch(harness, publisher if answering else None)
    harness.spin_until(lambda: publisher.get_subscription_count() > 0
                       and plant._pub_status.get_subscription_count() > 0)
    harness.collect(Float64MultiArray, 'profile/moisture', DATA_QOS)  # the plant starts
    harness.spin_for(watch.step(0))
    return model, u0, plant, publisher, watch


def test_a_silent_beam_holds_and_the_plant_advances(harness, tmp_path):
    """One beam answers every sample, the other never: three samples in, only it held."""
    model, u0, plant, _, watch = wired_plant(harness, tmp_path, 0.5, answering=True)
    positions = {b.name: harness.collect(Float64MultiArray, f'actuator_positions/{b.name}',
                                         DATA_QOS) for b in model.beams}
    status = harness.spin_for(watch.step(3), timeout_s=30.0)
    part = dict(zip((b.name for b in model.beams), model.beam_slices()))
    assert [s['held_beams'] for s in watch.statuses[:4]] == [
        {ANSWERING: 0, SILENT: k} for k in range(4)]
    assert [s['held_steps'] for s in watch.statuses[:4]] == [0, 1, 2, 3]
    assert status['waiting_for'] == [ANSWERING, SILENT]  # the held step cleared the rest
    np.testing.assert_array_equal(plant.sim.actuator_positions[part[ANSWERING]], answer(2))
    np.testing.assert_array_equal(plant.sim.actuator_positions[part[SILENT]], u0[part[SILENT]])
    harness.spin_until(lambda: all(positions.values()))
    np.testing.assert_array_equal(codec.from_msg(positions[SILENT][-1]), u0[part[SILENT]])
    assert plant.status()['rejected_setpoints'] == 0


def test_timeout_zero_waits_for_every_beam_and_a_live_timeout_releases_it(harness, tmp_path):
    """With 0 one beam's setpoints do not advance it (2 s); set to 0.3 s live, it advances."""
    model, u0, plant, publisher, watch = wired_plant(harness, tmp_path, 0.0, answering=False)
    publisher.publish(codec.to_msg(answer(0), 'actuator'))
    harness.spin_until(lambda: plant.status()['waiting_for'] == [SILENT])
    step1 = watch.step(1)
    harness.executor.spin_until_future_complete(step1, timeout_sec=2.0)  # must expire
    assert not step1.done() and plant.sim.step_index == 0
    (result,) = plant.set_parameters([Parameter('lockstep_timeout', value=0.3)])
    assert result.successful, result.reason
    status = harness.spin_for(step1)
    part = dict(zip((b.name for b in model.beams), model.beam_slices()))
    assert status['held_beams'] == {ANSWERING: 0, SILENT: 1} and status['held_steps'] == 1
    np.testing.assert_array_equal(plant.sim.actuator_positions[part[ANSWERING]], answer(0))
    np.testing.assert_array_equal(plant.sim.actuator_positions[part[SILENT]], u0[part[SILENT]])


def test_a_bad_live_timeout_is_refused_and_changes_nothing(harness):
    """-1, NaN, Inf and 2e9 s: refused for both models with the same reason; 1 s is taken."""
    plants = [harness.add(PlantSimNode(context=harness.context, parameter_overrides=[
        Parameter('lockstep_timeout', value=2.0), Parameter('model', value=model)]))
        for model in ('moisture_two_beams', 'paper_machine')]
    for value in (-1.0, math.nan, math.inf, 2e9):
        reasons = []
        for plant in plants:
            (result,) = plant.set_parameters([Parameter('lockstep_timeout', value=value)])
            assert not result.successful, value
            assert 'lockstep_timeout' in result.reason and str(value) in result.reason
            assert plant.get_parameter('lockstep_timeout').value == 2.0
            assert plant._timeout.timeout_s == 2.0
            reasons.append(result.reason)
        assert reasons[0] == reasons[1]
    for plant in plants:
        (result,) = plant.set_parameters([Parameter('lockstep_timeout', value=1.0)])
        assert result.successful and plant._timeout.timeout_s == 1.0
