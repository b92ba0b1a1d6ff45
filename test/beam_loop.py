"""
The in-process multi-beam loop the node tests share: a private rclpy world and beam_plant_sim.

:func:`start_beam_plant` writes a case's disturbance and starting positions (``beam_cases``) to
files and starts beam_plant_sim on them, in lockstep with whatever controller the test adds
(the world is the ``harness`` fixture of ``conftest.py``).
"""

from pathlib import Path
from typing import Any, Tuple

from beam_cases import case_model, case_profile  # noqa: I100 - the test folder's own helper
from cd_plant_sim.beam_node import BeamPlantNode
import numpy as np
from rclpy.parameter import Parameter
from ros_harness import RosHarness  # noqa: I100 - the test folder's own helper

__all__ = ['start_beam_plant']


def start_beam_plant(world: RosHarness, folder: Path, case: str = 'two_beams',
                     *extra: Parameter) -> Tuple[Any, np.ndarray, np.ndarray, BeamPlantNode]:
    """
    Start beam_plant_sim on a case; return (model, measured profile, u0, the plant node).

    The plant's disturbance is d = y - G u0 (so that it measures the case's profile with the
    actuators at u0) and its first positions are u0; ``extra`` parameters go to the plant
    (e.g. ``model`` for a case that is not a shipped file).
    """
    model = case_model(case)
    profile, u0 = case_profile(model)
    np.save(folder / 'd.npy', profile - model.interaction_matrix() @ u0)
    np.savetxt(folder / 'u0.txt', u0)
    plant = world.add(BeamPlantNode(context=world.context, parameter_overrides=[
        *extra, Parameter('disturbance_file', value=str(folder / 'd.npy')),
        Parameter('positions_file', value=str(folder / 'u0.txt'))]))
    return model, profile, u0, plant
