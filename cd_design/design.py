"""
The whole SVD/IMC robust design of a CD process, seed sections 3-5 (eq. 14, 29-31, 45-50).

``compute_design(model, params)`` runs: the economy SVD of P_CD (eq. 2), the epsilon mask of the
controllable modes (section 3.3), lambda (mu-optimal or given, section 4), the discrete mode
controllers at the sample time (eq. 29-31, :mod:`cd_design.siso`), and the mu curves of the one
SISO problem that, by Corollary 8, stands for every controlled mode. Nothing here imports rclpy.

The design parameters (names, types, defaults, ranges and units, the names of the ``design``
node) are the table :data:`cd_design.params.DESIGN_PARAMETERS`, checked by
:func:`cd_design.params.parse_design_params`; a ``weights`` mapping of
:meth:`cd_core.weights.Weights.from_dict` keys is accepted too. The method-dependent fields of a
design are a :class:`MethodFields`: :func:`imc_method` here, the full-order methods in
:mod:`cd_design.methods`.
"""

from dataclasses import dataclass, field, fields
import hashlib
import json
import math
from typing import Any, Dict, List, Mapping, Optional, Tuple, Union
import warnings

from cd_core.lti_bank import SisoBank
from cd_core.weights import Weights
from cd_design.frequency_grid import plant_frequency_grid
from cd_design.method_names import DESIGN_METHODS, FULL_ORDER_METHODS, IMC_DESIGN_METHODS
from cd_design.mu import MuCurve, robust_stability_mu
from cd_design.params import DesignConfig, parse_design_params
from cd_design.sampled import SampledPlant, spectral_radius
from cd_design.sampled_report import mode_loop_report, SampledReport
from cd_design.sampled_tuning import (imc_discrete_controller, sampled_fastest_robust_lambda,
                                      sampled_mu_optimal_lambda, sampled_nominal_lambda_limit,
                                      sampled_rs_peak)
from cd_design.siso import IMC_FORMS, imc_mode_bank, imc_parameters
from cd_design.svd import plant_svd
from cd_design.tuning import fastest_robust_lambda, imc_closed_loop, imc_mu_curve, imc_peaks
from cd_design.tuning import mu_optimal_lambda, nominal_lambda_limit, robust_stability_peak
import numpy as np
from numpy.typing import ArrayLike

__all__ = ['DESIGN_METHODS', 'Design', 'DesignSummary', 'MethodFields', 'compute_design',
           'design_hash', 'parse_design_params', 'read_only', 'robust_stability_mu_peak']

#: 1-D extras up to this size also go into the summary's ``details`` as lists.
_SUMMARY_LIST_SIZE = 32
#: How the summary's figures are labelled: which analysis guards the loop that runs.
ANALYSIS_NOTE = ('sampled: the loop as it runs (discrete controller, ZOH plant with its '
                 'whole-sample dead time, mu up to Nyquist), which every check uses; mu_peak, '
                 'mu_rs_peak and lambda_rs_limit_s at the top level: the continuous analysis '
                 'of the paper (seed section 4) at the same lambda')
#: Largest cond(A) of a stored mode controller before the design is flagged (issue 11).
MAX_COND_A = 1e8
#: A JSON scalar of ``Design.info``.
InfoValue = Union[str, int, float, bool]


@dataclass(frozen=True, eq=False)
class MethodFields:
    """
    The fields of a :class:`Design` that depend on the method (IMC, DK, full block).

    Attributes are those of :class:`Design` with the same names; every array is read-only.
    """

    modes: SisoBank
    lambda_s: float
    lambda_rs_limit_s: float
    omega_rad_s: np.ndarray
    mu: np.ndarray
    mu_rs: np.ndarray
    d_scales: np.ndarray
    mu_peak: float
    mu_peak_omega_rad_s: float
    extras: Dict[str, np.ndarray] = field(default_factory=dict)
    info: Dict[str, InfoValue] = field(default_factory=dict)
    sampled: Optional[SampledReport] = None
    flags: Tuple[str, ...] = ()
    mu_rs_peak: Optional[float] = None  # refined; None: the grid maximum of mu_rs

    def as_kwargs(self) -> Dict[str, Any]:
        """Return the fields by name (shallow: the arrays are shared, not copied)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class DesignSummary:
    """
    The summary of a design, as published on design/summary and written to design.yaml.

    Times in seconds (``lambda_min`` in minutes). ``lambda_s``, ``lambda_min`` and
    ``lambda_rs_limit_s`` are None without a value (NaN); the full-order methods have no single
    lambda, so :meth:`to_dict` leaves the lambda keys out and adds ``lambda_note`` and
    ``details`` (their ``info`` and short 1-D ``extras``). ``peak_at_grid_end``: the continuous
    mu or mu_rs maximum is the first or last grid point (``sampled`` has its own flag).
    """

    method: str
    form: str
    lambda_s: Optional[float]
    lambda_min: Optional[float]
    epsilon: float
    sample_time_s: float
    n_controlled: int
    n_modes: int
    n_lanes: int
    n_actuators: int
    mu_peak: float
    mu_peak_omega_rad_s: float
    mu_rs_peak: float
    lambda_rs_limit_s: Optional[float]
    sigma_max: float
    sigma_min_controlled: float
    theta_s: float
    tau_s: float
    tau_p_s: float
    weights: Dict[str, float]
    model_name: str
    model_fingerprint: str
    design_hash: str
    details: Optional[Dict[str, Union[InfoValue, List[float]]]] = None
    sampled: Optional[Dict[str, Any]] = None
    flags: Tuple[str, ...] = ()
    controller_cond_a: float = 1.0
    peak_at_grid_end: bool = False

    def to_dict(self) -> Dict[str, Any]:
        """Return the JSON-serializable mapping (strict JSON: no NaN)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != 'details'}
        out['weights'] = dict(self.weights)
        out['flags'] = list(self.flags)
        out['analysis'] = ANALYSIS_NOTE
        if self.method not in IMC_DESIGN_METHODS:
            # No single lambda: leave the keys out (a consumer keeps its own lambda).
            for key in ('lambda_s', 'lambda_min'):
                out.pop(key)
            out['lambda_note'] = f'the lambda parameter is not used by {self.method}'
            out['details'] = dict(self.details or {})
        return out


@dataclass(frozen=True, eq=False)
class Design:
    """
    A complete SVD controller design K = V Sigma_K U^T (eq. 14) with its robustness figures.

    Attributes
    ----------
    method : str
        One of :data:`DESIGN_METHODS`.
    u, v : numpy.ndarray
        The static decouplers U (m x r) and V (n x r).
    sigma : numpy.ndarray
        Singular values of P_CD, shape (r,).
    controlled : numpy.ndarray
        Boolean mask sigma > epsilon, shape (r,).
    modes : SisoBank
        The r discrete mode controllers; input U^T (y_target - y), output the mode move
        (see :mod:`cd_design.siso`); zero rows for uncontrolled modes.
    lambda_s, epsilon, sample_time_s : float
        IMC time constant (s; NaN for the full-order methods), the controllability threshold,
        the sample time (s).
    weights : Weights
        w_I, w_O, w_P (tau_p is ``weights.tau_p_s``).
    omega_rad_s, mu, mu_rs : numpy.ndarray
        Frequency grid (rad/s) and the robust-performance and robust-stability mu over it.
    d_scales : numpy.ndarray
        The optimal D-scales of the robust-performance mu, shape (N, 3).
    mu_peak, mu_peak_omega_rad_s, mu_rs_peak : float
        Peaks over frequency (and where the robust-performance peak is); refined between grid
        points for the IMC methods, the grid maxima otherwise.
    lambda_rs_limit_s : float
        The fastest robustly stable lambda (s) of eq. (35) for this form and these weights
        (NaN for the full-order methods).
    theta_s, tau_s : float
        The model's dead time and time constant (s).
    model_name, model_fingerprint : str
        The model's name and :meth:`CdModel.fingerprint`.
    design_hash : str
        SHA-256 over everything above that defines the controller (see :func:`design_hash`).
    extras : dict of str to numpy.ndarray
        Method-specific float arrays (``dk_full_order``: ``mu_per_step``, ``gamma_per_step``;
        ``full_block``: ``lambda_per_mode_s``, ``mode_peaks``, ``sweep_*``), see
        :mod:`cd_design.methods`; empty for the IMC methods.
    info : dict of str to scalar
        Method-specific JSON scalars (order, d1, d2, design_model, ...); empty for IMC.
    sampled : SampledReport
        The sampled loop's figures (:mod:`cd_design.sampled_report`): what guards the loop.
    flags : tuple of str
        What the design did not do as asked (a fallback of the method, each warned about).

    """

    method: str
    u: np.ndarray
    v: np.ndarray
    sigma: np.ndarray
    controlled: np.ndarray
    modes: SisoBank
    lambda_s: float
    epsilon: float
    sample_time_s: float
    weights: Weights
    omega_rad_s: np.ndarray
    mu: np.ndarray
    mu_rs: np.ndarray
    d_scales: np.ndarray
    mu_peak: float
    mu_peak_omega_rad_s: float
    mu_rs_peak: float
    lambda_rs_limit_s: float
    theta_s: float
    tau_s: float
    model_name: str
    model_fingerprint: str
    design_hash: str = field(default='')
    extras: Dict[str, np.ndarray] = field(default_factory=dict)
    info: Dict[str, InfoValue] = field(default_factory=dict)
    sampled: Optional[SampledReport] = None
    flags: Tuple[str, ...] = ()

    @property
    def form(self) -> str:
        """Return the IMC controller form, ``pi`` or ``pid`` ('' for the other methods)."""
        return self.method.split('_', 1)[1] if self.method in IMC_DESIGN_METHODS else ''

    @property
    def tau_p_s(self) -> float:
        """Return tau_p of the performance weight, seconds."""
        return self.weights.tau_p_s

    @property
    def n_controlled(self) -> int:
        """Return the number of controlled modes."""
        return int(np.count_nonzero(self.controlled))

    @property
    def peak_at_grid_end(self) -> bool:
        """Return True when the maximum of mu or mu_rs is the first or last grid point."""
        return any(curve.size > 0 and int(np.argmax(curve)) in (0, curve.size - 1)
                   for curve in (np.asarray(self.mu), np.asarray(self.mu_rs)))

    def new_mode_bank(self) -> SisoBank:
        """Return an independent copy of the mode controllers with zero state."""
        return SisoBank.from_rows(self.modes.to_rows(), self.sample_time_s)

    def summary(self) -> DesignSummary:
        """Return the design's summary: design/summary and design.yaml hold its ``to_dict``."""
        sig = self.sigma[self.controlled]
        details: Optional[Dict[str, Union[InfoValue, List[float]]]] = None
        if self.method not in IMC_DESIGN_METHODS:
            details = dict(self.info)
            details.update({key: [float(x) for x in value] for key, value in
                            sorted(self.extras.items())
                            if value.ndim == 1 and value.size <= _SUMMARY_LIST_SIZE})
        return DesignSummary(
            method=self.method, form=self.form, lambda_s=_finite(self.lambda_s),
            lambda_min=_finite(self.lambda_s / 60.0), epsilon=float(self.epsilon),
            sample_time_s=float(self.sample_time_s), n_controlled=self.n_controlled,
            n_modes=int(self.sigma.size), n_lanes=int(self.u.shape[0]),
            n_actuators=int(self.v.shape[0]), mu_peak=float(self.mu_peak),
            mu_peak_omega_rad_s=float(self.mu_peak_omega_rad_s),
            mu_rs_peak=float(self.mu_rs_peak), lambda_rs_limit_s=_finite(self.lambda_rs_limit_s),
            sigma_max=float(self.sigma[0]) if self.sigma.size else 0.0,
            sigma_min_controlled=float(sig.min()) if sig.size else 0.0,
            theta_s=float(self.theta_s), tau_s=float(self.tau_s), tau_p_s=float(self.tau_p_s),
            weights=self.weights.to_dict(), model_name=self.model_name,
            model_fingerprint=self.model_fingerprint, design_hash=self.design_hash,
            details=details, sampled=None if self.sampled is None else self.sampled.to_dict(),
            flags=tuple(self.flags), controller_cond_a=mode_cond_a(self.modes, self.controlled),
            peak_at_grid_end=self.peak_at_grid_end)


def mode_cond_a(modes: SisoBank, controlled: np.ndarray) -> float:
    """
    Return the largest cond(A) (2-norm) of the controlled modes' controllers (1 if none).

    Padding states (zero rows and columns of A, B and C: a PID with theta = 0 is a PI padded to
    order 2) are left out; capped at 1e300 (a singular A) for strict JSON.
    """
    worst = 1.0
    for i in np.flatnonzero(np.asarray(controlled, bool)) if modes.order else ():
        a = modes.a[i]
        used = ((modes.b[i] != 0) | (modes.c[i] != 0) | np.any(a != 0, axis=0)
                | np.any(a != 0, axis=1))
        if np.any(used):
            worst = max(worst, float(np.linalg.cond(a[np.ix_(used, used)])))
    return min(worst, 1e300)


def _finite(value: float) -> Optional[float]:
    """Return ``value`` as a float, or None for NaN/inf (strict JSON)."""
    value = float(value)
    return value if math.isfinite(value) else None


def design_hash(design: Design) -> str:
    """Return the SHA-256 hex digest of the controller-defining content of ``design``."""
    digest = hashlib.sha256(b'cd_design/1')
    scalars = {'method': design.method, 'lambda_s': float(design.lambda_s).hex(),
               'epsilon': float(design.epsilon).hex(),
               'sample_time_s': float(design.sample_time_s).hex(),
               'weights': {k: float(v).hex() for k, v in design.weights.to_dict().items()},
               'model_fingerprint': design.model_fingerprint}
    digest.update(json.dumps(scalars, sort_keys=True).encode())
    arrays = [design.u, design.v, design.sigma, design.controlled.astype(np.uint8),
              design.modes.to_rows()]
    if design.info or design.extras:  # IMC designs keep their version-1 hash
        digest.update(json.dumps(design.info, sort_keys=True).encode())
        for key in sorted(design.extras):
            digest.update(key.encode())
            arrays.append(np.asarray(design.extras[key], dtype=float))
    for array in arrays:
        digest.update(str(array.shape).encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def read_only(array: ArrayLike) -> np.ndarray:
    """Return a read-only copy of ``array`` (a design is a value)."""
    out = np.array(array)
    out.setflags(write=False)
    return out


def _imc_lambda(cfg: DesignConfig, theta: float, tau: float, omega: np.ndarray,
                omega_sampled: np.ndarray) -> Tuple[float, MuCurve, SampledReport]:
    """
    Return lambda, its continuous mu curve and the sampled lambda figures (issue 11).

    ``auto``: both mu-optimal lambdas are computed; ``lambda_choice`` picks one (the sampled
    loop's by default). A given lambda whose sampled loop is nominally unstable is refused.
    ``omega``, ``omega_sampled``: the plant's continuous and sampled grids.
    """
    form, weights, period = cfg.form, cfg.weights, cfg.sample_time_s
    sampled_limit = sampled_nominal_lambda_limit(theta, tau, period, form)
    continuous = mu_optimal_lambda(theta, tau, weights, form, omega)
    sampled = sampled_mu_optimal_lambda(theta, tau, period, weights, form, omega_sampled)
    figures = SampledReport(spectral_radius=math.nan, nominal_lambda_limit_s=sampled_limit,
                            lambda_rs_limit_s=sampled_fastest_robust_lambda(
                                theta, tau, period, weights, form, omega_sampled),
                            lambda_star_s=sampled.lambda_s,
                            continuous_lambda_star_s=continuous.lambda_s)
    if cfg.lambda_s is None:
        if cfg.lambda_choice == 'continuous':
            return continuous.lambda_s, continuous.curve, figures
        lambda_s = sampled.lambda_s
    else:
        lambda_s = cfg.lambda_s
        radius = spectral_radius(SampledPlant(theta, tau, period), imc_discrete_controller(
            form, lambda_s, theta, tau, period))
        if radius >= 1.0:
            raise ValueError(
                f'lambda {lambda_s:g} s: the sampled IMC-{form.upper()} loop (T = {period:g} s) '
                f'is nominally unstable (closed-loop pole magnitude {radius:.4f} >= 1); it '
                f'needs lambda > {sampled_limit:.4g} s (the continuous limit '
                f'{nominal_lambda_limit(theta, tau, form):.4g} s is not the sampled one)')
    return lambda_s, imc_mu_curve(lambda_s, theta, tau, weights, form, omega), figures


def imc_method(cfg: DesignConfig, theta: float, tau: float, sigma: np.ndarray,
               controlled: np.ndarray) -> MethodFields:
    """
    Return the method-dependent fields of the IMC-PI/PID design (section 5.3, eq. 29-31).

    The top-level mu curves are the paper's continuous analysis at the chosen lambda, on the
    plant's grid (:func:`cd_design.frequency_grid.plant_frequency_grid`) with both peaks
    refined; the ``sampled`` report holds the sampled loop's (filled in by
    :func:`compute_design`).

    Raises
    ------
    ValueError
        For a given lambda whose sampled loop is nominally unstable.

    """
    form, weights, n = cfg.form, cfg.weights, cfg.n_frequencies
    omega = plant_frequency_grid(theta, tau, n_points=n)
    omega_sampled = plant_frequency_grid(theta, tau, cfg.sample_time_s, n_points=n)
    lambda_s, curve, figures = _imc_lambda(cfg, theta, tau, omega, omega_sampled)
    rp, rs = imc_peaks(lambda_s, theta, tau, weights, form, omega, curve)
    mu_rs = robust_stability_mu(imc_closed_loop(lambda_s, theta, tau, weights, form, omega))
    bank = imc_mode_bank(imc_parameters(form, lambda_s, theta, tau), sigma, controlled,
                         cfg.sample_time_s)
    mu, mu_rs, d_scales, omega = (read_only(a) for a in (curve.mu, mu_rs, curve.d_scales, omega))
    return MethodFields(modes=bank, lambda_s=float(lambda_s),
                        lambda_rs_limit_s=fastest_robust_lambda(theta, tau, weights, form,
                                                                omega),
                        omega_rad_s=omega, mu=mu, mu_rs=mu_rs, d_scales=d_scales,
                        mu_peak=rp.value, mu_peak_omega_rad_s=rp.omega_rad_s, sampled=figures,
                        mu_rs_peak=rs.value)


def _sampled_figures(cfg: DesignConfig, result: MethodFields, theta: float, tau: float,
                     sigma: np.ndarray, controlled: np.ndarray) -> SampledReport:
    """Return the sampled report of a method's result; refuse a nominally unstable loop."""
    full_block = cfg.method == 'full_block'
    note = ('full_block: full-block uncertainty; its sampled mu is not computed (the '
            'continuous analysis only), nominal stability is' if full_block else '')
    omega = plant_frequency_grid(theta, tau, cfg.sample_time_s, n_points=cfg.n_frequencies)
    report = mode_loop_report(result.modes, sigma, controlled, theta, tau, cfg.weights,
                              with_mu=not full_block, note=note, omega_rad_s=omega)
    if result.sampled is not None:  # the IMC lambda figures
        lambdas = {k: v for k, v in result.sampled.to_dict().items()
                   if k.startswith(('nominal_lambda', 'lambda_', 'continuous_lambda'))}
        report = report.with_lambdas(**lambdas)
    if not report.spectral_radius < 1.0:
        raise ValueError(f'the sampled loop of the {cfg.method} design (T = '
                         f'{cfg.sample_time_s:g} s) is nominally unstable: closed-loop pole '
                         f'magnitude '
                         f'{report.spectral_radius:.4f} >= 1')
    if report.peak_at_grid_end:
        warnings.warn(f'{cfg.method}: a sampled mu peak lies at an end of the frequency grid',
                      RuntimeWarning)
    return report


def compute_design(model: Any, params: Optional[Mapping[str, Any]] = None) -> Design:
    """
    Return the robust SVD design of ``model`` (a :class:`cd_core.model.CdModel`).

    Parameters
    ----------
    model : CdModel
        Provides ``interaction_matrix()``, ``theta_s``, ``tau_s``, ``name``, ``fingerprint()``.
    params : mapping, optional
        Design parameters (module docstring); defaults give the paper's section 5.3 design.

    Raises
    ------
    ValueError
        On bad parameters, a lambda at or below the nominal stability limit, or an epsilon
        that leaves no controlled mode.

    """
    cfg = parse_design_params(params or {})
    theta, tau = float(model.theta_s), float(model.tau_s)
    svd = plant_svd(model.interaction_matrix())
    controlled = svd.controlled(cfg.epsilon).copy()
    if not np.any(controlled):
        raise ValueError(f'epsilon {cfg.epsilon} leaves no controlled mode '
                         f'(largest singular value {svd.sigma[0]:.4g})')
    method = imc_method
    if cfg.method in FULL_ORDER_METHODS:
        # Loaded on use: they pull in python-control and slycot, which a controller never needs.
        from cd_design.methods import dk_method, full_block_method
        method = dk_method if cfg.method == 'dk_full_order' else full_block_method
    result = method(cfg, theta, tau, svd.sigma, controlled)
    fields_ = result.as_kwargs()
    fields_['sampled'] = _sampled_figures(cfg, result, theta, tau, svd.sigma, controlled)
    fields_['flags'] = (result.flags + _conditioning_flags(cfg.method, result.modes, controlled)
                        + _grid_end_flags(cfg.method, result))
    rs_peak = fields_.pop('mu_rs_peak')
    return _finish(Design(method=cfg.method, u=svd.u, v=svd.v, sigma=svd.sigma,
                          controlled=controlled, epsilon=cfg.epsilon,
                          sample_time_s=cfg.sample_time_s, weights=cfg.weights,
                          mu_rs_peak=float(np.max(result.mu_rs) if rs_peak is None else rs_peak),
                          theta_s=theta, tau_s=tau, model_name=str(model.name),
                          model_fingerprint=model.fingerprint(), **fields_))


def _grid_end_flags(method: str, result: MethodFields) -> Tuple[str, ...]:
    """Return a flag (and warn) when a continuous mu or mu_rs maximum is at a grid end."""
    omega = result.omega_rad_s
    if not any(curve.size > 0 and int(np.argmax(curve)) in (0, curve.size - 1)
               for curve in (np.asarray(result.mu), np.asarray(result.mu_rs))):
        return ()
    warnings.warn(f'{method}: a continuous mu peak lies at an end of the frequency grid '
                  f'({omega[0]:.3g} .. {omega[-1]:.3g} rad/s): the worst frequency may lie '
                  'outside it', RuntimeWarning)
    return ('mu_peak_at_grid_end',)


def _conditioning_flags(method: str, modes: SisoBank,
                        controlled: np.ndarray) -> Tuple[str, ...]:
    """Return a flag (and warn) when a stored mode controller has cond(A) > MAX_COND_A."""
    cond = mode_cond_a(modes, controlled)
    if cond <= MAX_COND_A:
        return ()
    flag = (f'controller_cond_a: a stored {method} mode controller has cond(A) = {cond:.3g} > '
            f'{MAX_COND_A:g}')
    warnings.warn(flag, RuntimeWarning, stacklevel=3)
    return (flag,)


def _finish(design: Design) -> Design:
    """Freeze the mask and set the hash of a new design."""
    design.controlled.setflags(write=False)
    object.__setattr__(design, 'design_hash', design_hash(design))
    return design


def robust_stability_mu_peak(lambda_s: float, theta: float, tau: float,
                             weights: Optional[Weights] = None, form: str = 'pi',
                             sample_time_s: Optional[float] = None) -> float:
    """
    Return the robust-stability mu peak (eq. 35) of the IMC loop at ``lambda_s`` seconds.

    For the controller node's live lambda check: reject a lambda whose peak is >= 1. With
    ``sample_time_s`` (what the node passes) it is the sampled loop's, refined up to Nyquist
    (:func:`cd_design.sampled_tuning.sampled_rs_peak`, about 10 ms); without, the paper's
    continuous analysis (closed form, 0.2 ms). ``form`` is ``pi`` or ``pid`` (``imc_pi``/
    ``imc_pid`` accepted); theta and tau in seconds. Returns inf for a nominally unstable lambda.
    """
    form = form[4:] if form.startswith('imc_') else form
    if form not in IMC_FORMS:
        raise ValueError(f"controller form '{form}' is unknown (use one of {IMC_FORMS})")
    if sample_time_s is not None:
        return sampled_rs_peak(lambda_s, theta, tau, sample_time_s, weights or Weights(), form)
    return robust_stability_peak(lambda_s, theta, tau, weights or Weights(), form)
