"""
The in-process multi-beam loop the node tests share: a private rclpy world and plant_sim.

:func:`start_beam_plant` writes a case's profile and starting positions (``beam_cases``) to
files and starts plant_sim on them (a multi-beam model, 30 s samples), in lockstep with
whatever controller the test adds (the world is the ``harness`` fixture of ``conftest.py``).
"""

from pathlib import Path
from typing import Any, Tuple

from beam_cases import case_model, case_profile  # noqa: I100 - the test folder's own helper
from cd_plant_sim.node import PlantSimNode
import numpy as np
from rclpy.parameter import Parameter
from ros_harness import RosHarness  # noqa: I100 - the test folder's own helper

__all__ = ['start_beam_plant']


def start_beam_plant(world: RosHarness, folder: Path, case: str = 'two_beams',
                     *extra: Parameter) -> Tuple[Any, np.ndarray, np.ndarray, PlantSimNode]:
    """
    Start plant_sim on a case; return (model, measured profile, u0, the plant node).

    The plant's step disturbance is the case's profile (what it measures with the actuators
    at u0) and its first positions are u0; ``extra`` parameters go to the plant (e.g.
    ``model`` for a case that is not a shipped file; moisture_two_beams otherwise).
    """
    model = case_model(case)
    profile, u0 = case_profile(model)
    np.save(folder / 'profile.npy', profile)
    np.savetxt(folder / 'u0.txt', u0)
    given = {p.name: p for p in (
        Parameter('model', value='moisture_two_beams'), Parameter('sample_time', value=30.0),
        Parameter('disturbance', value='step_profile'),
        Parameter('disturbance_file', value=str(folder / 'profile.npy')),
        Parameter('positions_file', value=str(folder / 'u0.txt')), *extra)}
    plant = world.add(PlantSimNode(context=world.context,
                                   parameter_overrides=list(given.values())))
    return model, profile, u0, plant
