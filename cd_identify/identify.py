"""
Identification of a CD process from bump-test data: dynamics, response, mapping, gains, noise.

The steps (Gorinevsky and Gheorghe, IEEE TCST 11(5), 2003, in the separable form of seed eq. 40:
y(s) = p(s) P_CD u(s)):

1. the excitation signals (:func:`cd_identify.data.find_excitation`);
2. theta and tau by separable least squares (:mod:`cd_identify.dynamics`); with
   ``drift='auto'`` a residual whose lag-1 autocorrelation exceeds 0.5 (a drifting,
   random-walk disturbance) makes the fit run again on first differences, and says so;
3. the nonparametric responses H (m x q) at the fitted dynamics, with their standard errors;
4. each bumped actuator's centre located from its response (:mod:`cd_identify.locate`; no
   prior needed when the sheet lies inside the scan), then the damped cosine, gains and
   centres (:mod:`cd_identify.spatial`), the mapping across the centres
   (:mod:`cd_identify.mapping`), the noise and the fit quality of the whole model.

The result writes a model file (:meth:`Identification.model_dict`) that
:func:`cd_core.model.model_from_dict` loads, so plant_sim, the design and the controller take it
unchanged. Nothing here imports rclpy.
"""

from dataclasses import dataclass, field
import math
from typing import Any, Dict, List, Optional

from cd_core.model import CdModel, model_from_dict
from cd_core.model_forms import ModelUnits
from cd_identify.data import Excitation, ExperimentData, find_excitation, IdentifyError
from cd_identify.dynamics import DynamicsFit, fit_dynamics, fopdt_state
from cd_identify.locate import locate_centres, uniform_between
from cd_identify.mapping import fit_mapping, MappingFit
from cd_identify.spatial import fit_spatial, SpatialFit
import numpy as np

__all__ = ['Identification', 'IdentifyOptions', 'RESPONSE_FORMS', 'dither_offsets', 'identify',
           'rest_inputs', 'uniform_centres', 'yaml_ready']

RESPONSE_FORMS = ('damped_cosine', 'table')
DRIFT_MODELS = ('auto', 'constant', 'difference')
#: Lag-1 residual autocorrelation above which ``drift='auto'`` differences the data.
DRIFT_AUTOCORRELATION = 0.5


def uniform_centres(n_actuators: int, n_lanes: int) -> np.ndarray:
    """Return the uniform mapping's centres (0-based lanes), the default prior."""
    spacing = n_lanes / n_actuators
    return (spacing - 1.0) / 2.0 + spacing * np.arange(n_actuators)


@dataclass
class IdentifyOptions:
    """
    Choices of an identification; defaults suit a bump test of a few minutes' response.

    Attributes
    ----------
    max_delay_samples : int or None
        Largest dead time searched (default: a quarter of the samples, at most 30).
    tau_bounds_s : tuple or None
        Time constants searched (default T / 10 to N T / 4).
    reach_lanes : int or None
        Half-width of an actuator's response window (default 8 actuator spacings).
    drift : str
        ``auto``, ``constant`` (a constant per lane) or ``difference`` (random walk).
    response : str
        Form written to the model file: ``damped_cosine`` or ``table``.
    prior_centres : numpy.ndarray or None
        A measured mapping: each response found goes to the actuator of the nearest prior
        centre (default: none; the centres are located from the data).
    sheet_edges_lanes : tuple or None
        First and last lane the sheet covers (0-based): the uniform mapping between them is
        the reference of responses that cannot be assigned in order (default: the scan).
    units : ModelUnits
        Units and geometry copied into the model file.
    name : str
        Model name.
    known_excitation : Excitation or None
        Closed loop: the dither (groups and signals) that was added to the controller's
        setpoints. The rest of the input deviation (the controller's moves) enters the fit as
        its ``nuisance_components`` leading principal components, each with a free response,
        so the dither responses are estimated with the controller's effect regressed out.

    """

    max_delay_samples: Optional[int] = None
    tau_bounds_s: Optional[tuple] = None
    reach_lanes: Optional[int] = None
    drift: str = 'auto'
    response: str = 'damped_cosine'
    prior_centres: Optional[np.ndarray] = None
    sheet_edges_lanes: Optional[tuple] = None
    units: ModelUnits = field(default_factory=ModelUnits)
    name: str = 'identified'
    known_excitation: Optional[Excitation] = None
    nuisance_components: int = 12


@dataclass
class Identification:
    """Everything identified, the fit quality and what could not be identified (notes)."""

    data: ExperimentData
    options: IdentifyOptions
    excitation: Excitation
    dynamics: DynamicsFit
    drift: str
    responses: np.ndarray
    response_se: np.ndarray
    spatial: SpatialFit
    mapping: MappingFit
    gains: np.ndarray
    gains_identified: np.ndarray
    noise_std: float
    quality: Dict[str, float]
    notes: List[str]

    def model_dict(self) -> Dict[str, Any]:
        """Return the model file content (YAML-ready) of the identified model."""
        data, sp, dyn = self.data, self.spatial, self.dynamics
        peak = float(sp.shape(np.zeros(1))[0])
        reference = float(np.median(np.abs(self.gains)))
        if self.options.response == 'table':
            table = sp.table / sp.table[0]
            response = {'shape': 'table', 'coefficients': [float(c) for c in table]}
            profile = self.gains * sp.table[0]
        else:
            response = {'shape': 'damped_cosine', 'gain': reference,
                        'width_lanes': sp.width_lanes, 'attenuation': sp.attenuation,
                        'divergence': sp.divergence}
            profile = self.gains / reference
        centres = self.mapping.to_dict()
        out = {'name': self.options.name, 'n_actuators': data.n_actuators,
               'n_lanes': data.n_lanes, 'actuator_centres': centres, 'response': response,
               'gain_profile': {'shape': 'list', 'values': [float(g) for g in profile]},
               'dynamics': {'theta_s': dyn.theta_s, 'tau_s': dyn.tau_s}}
        out.update(self.options.units.to_dict())
        out['identified'] = {'theta_se_s': dyn.theta_se_s,
                             'tau_se_s': dyn.tau_se_s, 'sample_time_s': data.sample_time_s,
                             'noise_std': self.noise_std, 'peak_response_per_gain': peak,
                             'r_squared': self.quality['r_squared'],
                             'notes': list(self.notes)}
        return yaml_ready(out)

    def model(self) -> CdModel:
        """Return the identified model as :func:`cd_core.model.load_model` would."""
        return model_from_dict(self.model_dict())


def yaml_ready(value: Any) -> Any:
    """Return ``value`` with numpy scalars as Python numbers (for YAML), recursively."""
    if isinstance(value, dict):
        return {k: yaml_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [yaml_ready(v) for v in value]
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value


def _defaults(data: ExperimentData, options: IdentifyOptions) -> tuple:
    n_samples, t_s = data.n_samples, data.sample_time_s
    max_delay = options.max_delay_samples
    if max_delay is None:
        max_delay = max(1, min(30, n_samples // 4))
    bounds = options.tau_bounds_s or (t_s / 10.0, n_samples * t_s / 4.0)
    spacing = data.n_lanes / data.n_actuators
    reach = options.reach_lanes or int(math.ceil(8.0 * spacing))
    if options.prior_centres is not None:
        prior = np.asarray(options.prior_centres, dtype=float)
    elif options.sheet_edges_lanes is not None:
        first, last = (float(e) for e in options.sheet_edges_lanes)
        if not 0 <= first < last <= data.n_lanes - 1:
            raise IdentifyError(f'sheet edges {first:g}..{last:g} are not increasing lanes '
                                f'within 0..{data.n_lanes - 1}')
        prior = uniform_between(data.n_actuators, first, last)
    else:
        prior = uniform_centres(data.n_actuators, data.n_lanes)
    if prior.shape != (data.n_actuators,):
        raise IdentifyError(f'prior mapping has {prior.size} centres for {data.n_actuators} '
                            'actuators')
    return max_delay, bounds, reach, prior


def _centred(values: np.ndarray, difference: bool) -> np.ndarray:
    if difference:
        values = np.diff(values, axis=0)
    return values - values.mean(axis=0)


def dither_offsets(exc: Excitation, n_actuators: int) -> np.ndarray:
    """Return the dither's offset of every actuator per sample (N x n, actuator units)."""
    offsets = np.zeros((exc.signals.shape[0], n_actuators))
    for g, group in enumerate(exc.groups):
        offsets[:, group] += exc.signals[:, [g]]
    return offsets


def rest_inputs(inputs: np.ndarray, exc: Optional[Excitation]) -> np.ndarray:
    """
    Return the inputs before the experiment: u[0] less the dither's first offsets.

    A dither that starts at the first sample is already in u[0]; the plant was at rest at
    u[0] - dither[0] before it.
    """
    if exc is None:
        return inputs[0]
    return inputs[0] - dither_offsets(exc, inputs.shape[1])[0]


def _regressors(data: ExperimentData, options: IdentifyOptions, notes: List[str]) -> tuple:
    """Return the excitation and every input signal (the excitation's first, then nuisance)."""
    if options.known_excitation is None:
        exc = find_excitation(data)
        return exc, exc.signals
    exc = options.known_excitation
    if exc.signals.shape[0] != data.n_samples:
        raise IdentifyError(f'the dither has {exc.signals.shape[0]} samples, the data '
                            f'{data.n_samples}')
    offsets = dither_offsets(exc, data.n_actuators)
    rest = data.inputs - rest_inputs(data.inputs, exc) - offsets
    left, values, _ = np.linalg.svd(rest, full_matrices=False)
    r = min(options.nuisance_components, int(np.sum(values > 1e-9 * max(values[0], 1e-300))))
    captured = float(np.sum(values[:r] ** 2) / max(np.sum(values ** 2), 1e-300))
    notes.append(f'closed loop: the controller moves enter as {r} principal components '
                 f'({captured:.1%} of their energy); the dither responses are fitted')
    return exc, np.column_stack([exc.signals, left[:, :r] * values[:r]])


def _responses(data: ExperimentData, signals: np.ndarray, dyn: DynamicsFit,
               difference: bool):
    """Return H (m x q), its standard error per column, the residual and the regressors."""
    z = _centred(fopdt_state(signals, dyn.theta_s, dyn.tau_s, data.sample_time_s), difference)
    y = _centred(data.profiles, difference)
    coef, *_ = np.linalg.lstsq(z, y, rcond=None)
    residual = y - z @ coef
    dof = max(residual.size - coef.size - y.shape[1], 1)
    noise = math.sqrt(float(np.sum(residual ** 2)) / dof)
    if difference:
        noise /= math.sqrt(2.0)  # differencing white noise doubles its variance
    inv = np.linalg.pinv(z.T @ z)
    se = math.sqrt(float(np.sum(residual ** 2)) / dof) * np.sqrt(np.diag(inv))
    return coef.T, se, residual, noise


def _lag1(residual: np.ndarray) -> float:
    num = float(np.sum(residual[1:] * residual[:-1]))
    den = float(np.sum(residual ** 2))
    return num / den if den > 0 else 0.0


def _all_gains(n: int, actuators: np.ndarray, gains: np.ndarray, notes: List[str]) -> tuple:
    identified = np.zeros(n, dtype=bool)
    identified[actuators] = True
    full = np.interp(np.arange(n), actuators, gains)
    if not identified.all():
        notes.append(f'gains of {n - actuators.size} actuators not bumped or not identified '
                     'are interpolated linearly between identified neighbours (held at the '
                     'ends)')
    return full, identified


def _quality(data, exc, signals, responses, dyn, sp, gains, mapping, difference
             ) -> Dict[str, float]:
    """R^2 and residual 2-sigma of the parametric model (at the dead time written)."""
    lanes = np.arange(data.n_lanes, dtype=float)
    cols = []
    for group in exc.groups:
        c = mapping.centres[group]
        cols.append(sp.shape(lanes[:, None] - c[None, :]) @ gains[group])
    # Nuisance (closed-loop controller) components keep their nonparametric responses.
    h = np.column_stack(cols + [responses[:, len(exc.groups):]])
    z = _centred(fopdt_state(signals, dyn.theta_s, dyn.tau_s, data.sample_time_s), difference)
    y = _centred(data.profiles, difference)
    residual = y - z @ h.T
    r2 = 1.0 - float(np.sum(residual ** 2)) / float(np.sum(y ** 2))
    signal = z @ h.T
    return {'r_squared': r2,
            'residual_2sigma': float(np.median(2.0 * np.std(residual, axis=1))),
            'response_2sigma_peak': float(np.max(2.0 * np.std(signal, axis=1))),
            'spatial_r_squared': sp.r_squared}


def identify(data: ExperimentData, options: Optional[IdentifyOptions] = None) -> Identification:
    """
    Identify the model of a CD process from an experiment.

    Raises
    ------
    IdentifyError
        For data without excitation, without a response above the noise, with responses of
        both signs, or of inconsistent sizes (the message says which).

    """
    options = options or IdentifyOptions()
    if options.response not in RESPONSE_FORMS:
        raise IdentifyError(f'response form {options.response!r} is not one of {RESPONSE_FORMS}')
    if options.drift not in DRIFT_MODELS:
        raise IdentifyError(f'drift model {options.drift!r} is not one of {DRIFT_MODELS}')
    max_delay, bounds, reach, prior = _defaults(data, options)
    notes: List[str] = []
    exc, signals = _regressors(data, options, notes)
    difference = options.drift == 'difference'
    dyn = fit_dynamics(data.profiles, signals, data.sample_time_s, max_delay, bounds,
                       difference)
    responses, se, residual, noise = _responses(data, signals, dyn, difference)
    if options.drift == 'auto' and _lag1(residual) > DRIFT_AUTOCORRELATION:
        notes.append(f'residual lag-1 autocorrelation {_lag1(residual):.2f} > '
                     f'{DRIFT_AUTOCORRELATION}: a drifting disturbance; fitted on first '
                     'differences')
        difference = True
        dyn = fit_dynamics(data.profiles, signals, data.sample_time_s, max_delay, bounds,
                           True)
        responses, se, residual, noise = _responses(data, signals, dyn, True)
    q = len(exc.groups)
    located = locate_centres(responses[:, :q], se[:q], exc.groups, prior,
                             options.prior_centres is not None)
    notes.extend(located.notes)
    sp = fit_spatial(responses[:, :q], se[:q], exc.groups, located.centres, reach)
    if sp.weak:
        notes.append(f'no response above the noise at bumped actuators {sp.weak[:20]}: not '
                     'fitted')
    mapping = fit_mapping(sp.actuators, sp.centres, sp.centres_se, prior)
    notes.extend(mapping.notes)
    gains, identified = _all_gains(data.n_actuators, sp.actuators, sp.gains, notes)
    quality = _quality(data, exc, signals, responses, dyn, sp, gains, mapping, difference)
    return Identification(data, options, exc, dyn, 'difference' if difference else 'constant',
                          responses[:, :q], se[:q], sp, mapping, gains, identified, noise,
                          quality, notes)
