"""
The coordinates the SVD controller runs in, for any model: unscaled, or the scaled stack.

A single-beam model's design is on P_CD itself (seed eq. 2): the controller takes the profile
and the positions as they are. A model of several beams or measurements is designed on the
scaled stacked plant G_s = W_y G W_u^-1 (:mod:`cd_design.stacked`): the controller then takes
y_s = W_y y, x = W_u u and the target W_y t, and its limits are those of x; the setpoints go
back out as u = x / w_u. :class:`ModelScaling` is that conversion, one O(m + n) product per
sample and nothing at all for a single-beam model. Nothing here imports rclpy.
"""

from dataclasses import dataclass
from typing import Optional

from cd_core.limits import ActuatorLimits
from cd_core.model import CdModel
from cd_design.stacked import stacked_problem
import numpy as np

__all__ = ['ModelScaling']


@dataclass(frozen=True, eq=False)
class ModelScaling:
    """
    The controller's coordinates of a model.

    Attributes
    ----------
    input_scale, output_scale : numpy.ndarray or None
        w_u (n,) and w_y (m,); None for a single-beam model (no scaling).
    gain : numpy.ndarray or None
        The plant the design's U and V decouple (G_s, or P_CD of a single-beam model).
    target : numpy.ndarray or None
        The target profile in controller coordinates (W_y t); None: flat (single-beam).
    limits : ActuatorLimits or None
        The limits of x (the model file's, scaled) for a multi-beam model; None: the node's
        limit parameters (single-beam).

    """

    input_scale: Optional[np.ndarray]
    output_scale: Optional[np.ndarray]
    gain: Optional[np.ndarray]
    target: Optional[np.ndarray]
    limits: Optional[ActuatorLimits]

    @classmethod
    def of(cls, model: CdModel, beam_topics: bool) -> 'ModelScaling':
        """
        Return the coordinates of ``model``; ``beam_topics``: a file with ``beams:``.

        A 1 x 1 model is designed unscaled (:func:`cd_design.stacked.model_design`); one read
        from a ``beams:`` file still takes its limits and target from the file.
        """
        if model.is_single:
            if not beam_topics:
                return cls(None, None, model.interaction_matrix(), None, None)
            return cls(None, None, model.interaction_matrix(), model.target(), model.limits())
        problem = stacked_problem(model)
        return cls(problem.input_scale, problem.output_scale, problem.scaled_gain,
                   problem.output_scale * problem.target, problem.scaled_limits())

    def positions(self, actuators: np.ndarray) -> np.ndarray:
        """Return actuator positions u as x = W_u u (the same array when unscaled)."""
        return actuators if self.input_scale is None else self.input_scale * actuators

    def actuators(self, setpoints: np.ndarray) -> np.ndarray:
        """Return controller setpoints x as u = x / w_u (the same array when unscaled)."""
        return setpoints if self.input_scale is None else setpoints / self.input_scale

    def profile(self, measured: np.ndarray) -> np.ndarray:
        """Return a measured y as y_s = W_y y (NaN stays: a missing bin; same array unscaled)."""
        return measured if self.output_scale is None else self.output_scale * measured
