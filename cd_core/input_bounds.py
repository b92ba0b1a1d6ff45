"""
Physical bounds on the arrays a node takes: values beyond them are refused, never computed with.

A profile of 1e308 is finite but overflows the first matrix-vector product (U^T y): the
arithmetic then fills the log with numpy warnings and the actuators could get Inf. So each input
is checked against a bound taken from the model, with a wide margin (a real sheet never comes
near it; a corrupt or hostile message does):

- actuator setpoints (plant_sim): ``SAFETY`` x the actuator span, the larger of |minimum| and
  |maximum| of the range, or ``ACTUATOR_SPAN`` actuator units when the range is unlimited (with
  per-zone limits, the largest zone span);
- profiles (svd_controller): ``SAFETY`` x (max_i sum_j |G_ij| span_j + ``DISTURBANCE_MARGIN``),
  the largest response any bin can show to actuators anywhere in their spans (span_j of zone j:
  of the limits given, else of the model's own per-beam limits) plus the largest disturbance
  allowed for, in output units. For a single-beam model with one range it is
  ||P_CD||_inf x span + margin.

For the paper machine with unlimited actuators: setpoints beyond 1e4 mils and profiles beyond
3.67e4 lbs are refused.
"""

from typing import Optional

from cd_core.limits import ActuatorLimits
from cd_core.model import CdModel
from cd_core.ros.codec import CodecError
import numpy as np

__all__ = ['ACTUATOR_SPAN', 'DISTURBANCE_MARGIN', 'SAFETY', 'actuator_span', 'check_bound',
           'profile_bound', 'setpoint_bound']

#: Margin on every bound.
SAFETY = 10.0
#: Actuator span (actuator units) assumed when the range is unlimited: 1000 mils = 1 inch.
ACTUATOR_SPAN = 1e3
#: Largest output disturbance allowed for (output units), beyond the actuators' response.
DISTURBANCE_MARGIN = 1e3


def _zone_spans(limits: ActuatorLimits) -> np.ndarray:
    """Return max(|lower|, |upper|) per zone, :data:`ACTUATOR_SPAN` where unbounded."""
    span = np.maximum(np.abs(limits.lower), np.abs(limits.upper))
    return np.where(np.isfinite(span), span, ACTUATOR_SPAN)


def actuator_span(limits: Optional[ActuatorLimits] = None, zones: slice = slice(None)) -> float:
    """Return max(|minimum|, |maximum|) of the zones' finite ranges (the largest), else 1000."""
    if limits is None:
        return ACTUATOR_SPAN
    spans = _zone_spans(limits)
    return float(np.max(spans[zones] if spans.ndim else spans, initial=0.0))


def setpoint_bound(limits: Optional[ActuatorLimits] = None, zones: slice = slice(None)) -> float:
    """Return the largest |setpoint| accepted (actuator units), for ``zones`` of the stack."""
    return SAFETY * actuator_span(limits, zones)


def profile_bound(model: CdModel, limits: Optional[ActuatorLimits] = None) -> float:
    """Return the largest |profile value| accepted (output units) for a model (any beams)."""
    if limits is not None:
        spans = np.full(model.n_zones, actuator_span(limits))
    else:
        spans = _zone_spans(model.limits())
    gain = float((np.abs(model.interaction_matrix()) @ spans).max())
    return SAFETY * (gain + DISTURBANCE_MARGIN)


def check_bound(values: np.ndarray, bound: float, what: str) -> np.ndarray:
    """
    Return the values unchanged if none is beyond +-bound; NaN (a missing lane) passes.

    +-Inf is beyond any finite bound and refused, as is every finite value beyond it.

    Raises
    ------
    CodecError
        Naming how many values exceed the bound, the first index and the bound.

    """
    # One reduction in the common case; fmax skips NaN, so a NaN lane hides no huge one.
    if np.fmax.reduce(np.abs(values), axis=None, initial=0.0) <= bound:
        return values
    beyond = np.flatnonzero(np.abs(values) > bound)  # NaN compares False: passes through
    if beyond.size:
        first = int(beyond[0])
        raise CodecError(f'{what}: {beyond.size} value(s) beyond the physical bound +-{bound:.3g} '
                         f'(first at index {first}: {float(values.flat[first]):.3g})')
    return values
