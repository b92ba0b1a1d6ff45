"""
The SVD design of a stacked multi-beam problem: scaling, then the SVD.

The stacked plant y = G u + d (:class:`cd_core.model.CdModel`) mixes units (moisture in %,
weight in g/m^2; actuators in %, mm, kW) and resolutions (14 wide zones next to 91 narrow ones).
Before the SVD it is scaled,

    G_s = W_y G W_u^-1,   y_s = W_y y,   x = W_u u,

with diagonal W_y and W_u chosen as follows.

- Outputs: bin k of measurement p gets w_y = weight_p / sqrt(N_p) on the sheet (N_p on-sheet
  bins) and 0 off the sheet. Then ||W_y (y - t)||^2 = sum_p weight_p^2 var_p + bias terms: each
  property counts by its weight per unit of the property (set weight_p = 1 / the 2-sigma one
  would accept, to trade % of moisture against g/m^2), not by how many bins its scanner has, and
  off-sheet bins, which no actuator reaches, count not at all.
- Inputs: zone j of beam b gets w_u = 1 / span_b, the beam's mean range (maximum - minimum) over
  its bounded zones (1 for an unbounded beam). A move then counts as a fraction of what the
  beam can do. This is the metric the controller's limits projection and the epsilon cut act in:
  without it a beam in kW would swamp one in %. The spatial resolution is deliberately not
  scaled away: a wide zone moves more sheet per fraction of its range, so its columns of G_s
  are larger and the top (low spatial frequency) modes use mostly the coarse beam, the fine
  modes the narrow zones, which is how the two beams should share the work.

The per-mode robust design is then today's (:func:`cd_design.design.compute_design`) on G_s when
every pair has the same dynamics p(s) (the paper's per-mode problem, eq. 25-31); the design
carries w_u and w_y as its extras ``input_scale`` and ``output_scale`` (saved in the design
files), and the model's fingerprint. When the pairs differ in dead time the controller makes
the stacked plant p_0(s) G with whole-sample delays per beam and measurement
(:mod:`cd_core.compensation`); the design is then the one of p_0(s) G, and it carries the delays
as the extras ``beam_delay_samples`` and ``measurement_delay_samples`` (a controller refuses a
design whose delays are not the ones it applies). Pairs that no such delays equalise (time
constants that differ, dead times that are not a measurement part plus a beam part, or a delay
that is not a whole number of samples) are refused with the reason, rather than designed for
the wrong plant. :func:`model_design` is the design of any model: the paper's unscaled design
of a 1 x 1 model, the scaled stacked one otherwise.
"""

from dataclasses import dataclass, replace
from typing import Any, Dict, Mapping, Optional, Tuple

from cd_core.compensation import dynamics_compensation
from cd_core.limits import ActuatorLimits
from cd_core.model import CdModel
from cd_design.design_types import Design, design_hash, read_only
from cd_design.svd import plant_svd, PlantSvd
import numpy as np

__all__ = ['StackedPlant', 'StackedProblem', 'compensation_summary', 'model_design',
           'stacked_design', 'stacked_problem']


@dataclass(frozen=True, eq=False)
class StackedProblem:
    """
    The scaled stacked problem of a :class:`cd_core.model.CdModel`.

    Attributes
    ----------
    gain : numpy.ndarray
        G (m x n), measurement units per actuator unit, unscaled.
    output_scale, input_scale : numpy.ndarray
        The diagonals w_y (m,) and w_u (n,).
    svd : PlantSvd
        The economy SVD of G_s = W_y G W_u^-1.
    limits : ActuatorLimits
        The actuator limits in actuator units.
    target : numpy.ndarray
        The stacked target profile t (m,).

    """

    gain: np.ndarray
    output_scale: np.ndarray
    input_scale: np.ndarray
    svd: PlantSvd
    limits: ActuatorLimits
    target: np.ndarray

    @property
    def scaled_gain(self) -> np.ndarray:
        """Return G_s = W_y G W_u^-1 (m x n)."""
        return np.asarray(self.output_scale[:, None] * self.gain / self.input_scale[None, :])

    def scaled_limits(self) -> ActuatorLimits:
        """Return the limits of x = W_u u."""
        return self.limits.scaled(self.input_scale)


def _input_scale(model: CdModel) -> np.ndarray:
    scales = []
    for beam in model.beams:
        span = beam.span[np.isfinite(beam.span) & (beam.span > 0)]
        scales.append(np.full(beam.n_zones, 1.0 / float(np.mean(span)) if span.size else 1.0))
    return np.concatenate(scales)


def _output_scale(model: CdModel) -> np.ndarray:
    scales = []
    for meas in model.measurements:
        n_on = meas.last - meas.first + 1
        scales.append(np.where(meas.on_sheet, meas.weight / np.sqrt(n_on), 0.0))
    return np.concatenate(scales)


def stacked_problem(model: CdModel) -> StackedProblem:
    """Return the scaled stacked problem of ``model`` (the scaling of the module docstring)."""
    gain = model.interaction_matrix()
    w_y, w_u = _output_scale(model), _input_scale(model)
    svd = plant_svd(w_y[:, None] * gain / w_u[None, :])
    return StackedProblem(gain=gain, output_scale=w_y, input_scale=w_u, svd=svd,
                          limits=model.limits(), target=model.target())


@dataclass(frozen=True, eq=False)
class StackedPlant:
    """
    The scaled stacked plant in the form :func:`cd_design.design.compute_design` designs for.

    ``interaction_matrix()`` is G_s; theta and tau are p_0(s), the pairs' compensated dynamics
    (:func:`cd_core.compensation.dynamics_compensation`); the
    fingerprint is the model's (:meth:`cd_core.model.CdModel.fingerprint`), so a controller of
    that model takes the design.
    """

    name: str
    scaled_gain: np.ndarray
    theta_s: float
    tau_s: float
    model_fingerprint: str

    def interaction_matrix(self) -> np.ndarray:
        """Return G_s (m x n)."""
        return self.scaled_gain

    def fingerprint(self) -> str:
        """Return the model's SHA-256 fingerprint."""
        return self.model_fingerprint


def stacked_design(model: CdModel,
                   params: Optional[Mapping[str, Any]] = None) -> Tuple[Design, StackedProblem]:
    """
    Return (design, problem): the robust per-mode design of the scaled stacked plant.

    Raises
    ------
    cd_core.model.ModelError
        When no delays per beam and measurement give the pairs one p(s) (module docstring).
    ValueError
        For design parameters :func:`cd_design.design.compute_design` refuses.

    """
    from cd_design.design import compute_design  # the mu machinery only when designing
    from cd_design.params import parse_design_params
    period = parse_design_params(params or {}).sample_time_s
    comp = dynamics_compensation(model, period)
    problem = stacked_problem(model)
    plant = StackedPlant(model.name, problem.scaled_gain, comp.theta_s, comp.tau_s,
                         model.fingerprint())
    design = compute_design(plant, params)
    extras = {**design.extras, 'input_scale': read_only(problem.input_scale),
              'output_scale': read_only(problem.output_scale)}
    if not comp.is_identity:
        extras['beam_delay_samples'] = read_only(np.array(comp.beam_delay_samples, dtype=float))
        extras['measurement_delay_samples'] = read_only(
            np.array(comp.measurement_delay_samples, dtype=float))
    scaled = replace(design, extras=extras, design_hash='')
    object.__setattr__(scaled, 'design_hash', design_hash(scaled))
    return scaled, problem


def model_design(model: CdModel, params: Optional[Mapping[str, Any]] = None) -> Design:
    """
    Return the design of any model: a 1 x 1 model's as the paper, else the scaled stacked one.

    Raises
    ------
    cd_core.model.ModelError
        For a model of several beams or measurements whose pairs no delays equalise.
    ValueError
        For design parameters :func:`cd_design.design.compute_design` refuses.

    """
    if model.is_single:
        from cd_design.design import compute_design
        return compute_design(model, params)
    return stacked_design(model, params)[0]


def compensation_summary(model: CdModel, sample_time_s: float) -> Dict[str, Any]:
    """
    Return the compensation a stacked design at T is for, by name: p_0(s), the delays, the price.

    ``theta_s``, ``tau_s``: p_0(s) (s); ``beam_delay_samples`` and ``measurement_delay_samples``
    per beam and measurement name (samples of ``sample_time_s``); ``added_delay_s`` per acting
    pair (``measurement/beam``): the dead time the delays add to it (s), the price of the common
    p_0(s); ``note``: the same in one line for a person.

    Raises
    ------
    cd_core.model.ModelError
        When no delays per beam and measurement give the pairs one p(s) (module docstring).

    """
    comp = dynamics_compensation(model, sample_time_s)
    period = comp.sample_time_s
    beams = dict(zip((b.name for b in model.beams), comp.beam_delay_samples))
    measurements = dict(zip((m.name for m in model.measurements),
                            comp.measurement_delay_samples))
    delays = [f'{kind} {name} {k} samples ({k * period:g} s)'
              for kind, named in (('beam', beams), ('measurement', measurements))
              for name, k in named.items() if k]
    added = ', '.join(f'{name} +{extra:g} s' for name, extra in comp.added_delay_s.items())
    note = (f'designed for p_0(s) = exp(-{comp.theta_s:g} s) / ({comp.tau_s:g} s + 1): delays '
            f"{', '.join(delays) or 'none'}; added dead time {added}")
    return {'theta_s': comp.theta_s, 'tau_s': comp.tau_s, 'sample_time_s': period,
            'beam_delay_samples': beams, 'measurement_delay_samples': measurements,
            'added_delay_s': dict(comp.added_delay_s), 'note': note}
