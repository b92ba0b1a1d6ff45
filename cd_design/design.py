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
:mod:`cd_design.methods`. The design as a value (:class:`Design`, its summary and hash) is
:mod:`cd_design.design_types`, re-exported here.
"""

import math
from typing import Any, Mapping, Optional, Tuple
import warnings

from cd_core.lti_bank import SisoBank
from cd_core.weights import Weights
from cd_design.design_types import (Design, design_hash, DesignSummary, InfoValue, MAX_COND_A,
                                    MethodFields, mode_cond_a, read_only)
from cd_design.frequency_grid import plant_frequency_grid
from cd_design.harmonic_tuning import (exact_fastest_robust_lambda, exact_mu_optimal_lambda,
                                       exact_rs_peak)
from cd_design.method_names import DESIGN_METHODS, FULL_ORDER_METHODS
from cd_design.mu import MuCurve, robust_stability_mu
from cd_design.params import DesignConfig, parse_design_params
from cd_design.sampled import SampledPlant, spectral_radius
from cd_design.sampled_report import mode_loop_report, SampledReport
from cd_design.sampled_tuning import (imc_discrete_controller, sampled_fastest_robust_lambda,
                                      sampled_nominal_lambda_limit)
from cd_design.siso import IMC_FORMS, imc_mode_bank, imc_parameters
from cd_design.svd import plant_svd
from cd_design.tuning import fastest_robust_lambda, imc_closed_loop, imc_mu_curve, imc_peaks
from cd_design.tuning import mu_optimal_lambda, nominal_lambda_limit, robust_stability_peak
import numpy as np

__all__ = ['DESIGN_METHODS', 'Design', 'DesignSummary', 'InfoValue', 'MethodFields',
           'compute_design', 'design_hash', 'mode_cond_a', 'parse_design_params', 'read_only',
           'robust_stability_mu_peak']


def _imc_lambda(cfg: DesignConfig, theta: float, tau: float, omega: np.ndarray,
                omega_sampled: np.ndarray) -> Tuple[float, MuCurve, SampledReport]:
    """
    Return lambda, its continuous mu curve and the sampled lambda figures (issue 11).

    ``auto``: both mu-optimal lambdas are computed; ``lambda_choice`` picks one (the sampled
    loop's by default). A given lambda whose sampled loop is nominally unstable is refused.
    ``omega``, ``omega_sampled``: the plant's continuous and sampled grids.
    """
    form, weights, period = cfg.form, cfg.weights, cfg.sample_time_s
    alpha = cfg.estimator_alpha
    sampled_limit = sampled_nominal_lambda_limit(theta, tau, period, form, estimator_alpha=alpha)
    continuous = mu_optimal_lambda(theta, tau, weights, form, omega)
    exact_star = exact_mu_optimal_lambda(theta, tau, period, weights, form, omega_sampled,
                                         guess_s=continuous.lambda_s, estimator_alpha=alpha)[0]
    hold_limit = sampled_fastest_robust_lambda(theta, tau, period, weights, form, omega_sampled,
                                               estimator_alpha=alpha)
    figures = SampledReport(spectral_radius=math.nan, nominal_lambda_limit_s=sampled_limit,
                            lambda_rs_limit_s=exact_fastest_robust_lambda(
                                theta, tau, period, weights, form, omega_sampled, hold_limit,
                                estimator_alpha=alpha),
                            lambda_star_s=exact_star,
                            continuous_lambda_star_s=continuous.lambda_s,
                            constant_hold_lambda_rs_limit_s=hold_limit)
    if cfg.lambda_s is None:
        if cfg.lambda_choice == 'continuous':
            return continuous.lambda_s, continuous.curve, figures
        lambda_s = exact_star
    else:
        lambda_s = cfg.lambda_s
        radius = spectral_radius(SampledPlant(theta, tau, period, alpha),
                                 imc_discrete_controller(form, lambda_s, theta, tau, period))
        if radius >= 1.0:
            raise ValueError(
                f'lambda {lambda_s:g} s: the sampled IMC-{form.upper()} loop (T = {period:g} s) '
                f'is nominally unstable (closed-loop pole magnitude {radius:.4f} >= 1); it '
                f'needs lambda > {sampled_limit:.4g} s (the continuous limit '
                f'{nominal_lambda_limit(theta, tau, form):.4g} s is not the sampled one)')
    # The continuous lambda*'s D-scales start the curve's (a neighbouring lambda's: fewer steps).
    return lambda_s, imc_mu_curve(lambda_s, theta, tau, weights, form, omega,
                                  log_d0=continuous.log_d), figures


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
    omega = plant_frequency_grid(theta, tau, n_points=n, low_period_s=cfg.sample_time_s)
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
                              with_mu=not full_block, note=note, omega_rad_s=omega,
                              estimator_alpha=cfg.estimator_alpha)
    if result.sampled is not None:  # the IMC lambda figures
        lambdas = {k: v for k, v in result.sampled.to_dict().items()
                   if 'lambda' in k}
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
                             sample_time_s: Optional[float] = None,
                             estimator_alpha: float = 1.0) -> float:
    """
    Return the robust-stability mu peak (eq. 35) of the IMC loop at ``lambda_s`` seconds.

    For the controller node's live lambda check: reject a lambda whose peak is >= 1. With
    ``sample_time_s`` (what the node passes) it is the sampled loop's upper bound that holds
    for every stable LTI perturbation of the weights, refined up to Nyquist
    (:func:`cd_design.harmonic_tuning.exact_rs_peak`, about 10 ms); without, the paper's
    continuous analysis (closed form, 0.2 ms). ``estimator_alpha`` < 1: the scanner's MD/CD
    filter in the sampled loop. ``form`` is ``pi`` or ``pid`` (``imc_pi``/
    ``imc_pid`` accepted); theta and tau in seconds. Returns inf for a nominally unstable lambda.
    """
    form = form[4:] if form.startswith('imc_') else form
    if form not in IMC_FORMS:
        raise ValueError(f"controller form '{form}' is unknown (use one of {IMC_FORMS})")
    if sample_time_s is not None:
        return exact_rs_peak(lambda_s, theta, tau, sample_time_s, weights or Weights(), form,
                             estimator_alpha=estimator_alpha)
    return robust_stability_peak(lambda_s, theta, tau, weights or Weights(), form)
