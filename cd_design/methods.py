"""
The full-order design methods of :func:`cd_design.design.compute_design`, seed sections 5.2, 5.4.

``dk_full_order`` (:mod:`cd_design.dk`): one SISO DK-iteration for sigma = 1, every mode
k_i = k / sigma_i (Theorem 5, eq. 25). ``full_block`` (:mod:`cd_design.full_block`): shared
constant scales (d1, d2) and an IMC-PI lambda per mode, plus the mu-against-epsilon sweep
(:mod:`cd_design.full_block_sweep`).

Each function returns the :class:`cd_design.design.MethodFields` of its method: the mode bank,
the mu curves and D-scales, ``lambda_s`` and ``lambda_rs_limit_s`` (NaN: neither method has a
single IMC lambda; full_block's per-mode lambdas are in ``extras`` and their median in
``info``), ``extras`` (arrays) and ``info`` (JSON scalars).
"""

from typing import Dict, Optional

from cd_core.anti_windup import anti_windup_gains
from cd_core.weights import Weights
from cd_design.design import Design, InfoValue, MethodFields, read_only
from cd_design.dk import dk_full_order, dk_mode_bank
from cd_design.dk_discrete import dk_frequency_grid
from cd_design.frequency_grid import seed_scaled_grid
from cd_design.full_block import full_block_design, full_block_mode_bank
from cd_design.full_block import FullBlockResult
from cd_design.full_block_sweep import EpsilonSweep, mu_against_epsilon
from cd_design.method_names import FULL_ORDER_METHODS
from cd_design.mu import closed_loop_from_responses, fopdt_response
from cd_design.mu import mu_upper_bound, robust_stability_mu
from cd_design.params import DesignConfig
from cd_design.realization import ConditionedRealization
from cd_design.siso import controller_response, imc_parameters
import numpy as np

__all__ = ['FULL_ORDER_METHODS', 'dk_frequency_grid', 'dk_method', 'epsilon_sweep_of',
           'full_block_method']

_SWEEP = ('epsilon', 'n_controlled', 'mu', 'd1', 'd2')


def dk_method(cfg: DesignConfig, theta: float, tau: float, sigma: np.ndarray,
              controlled: np.ndarray) -> MethodFields:
    """Return the method-dependent Design fields of the DK-iteration design (section 5.2)."""
    period, model = cfg.sample_time_s, cfg.dk_design_model
    reduced = cfg.dk_reduced
    omega = dk_frequency_grid(model, cfg.n_frequencies, period, theta, tau)
    res = dk_full_order(theta, tau, cfg.weights, period, omega_rad_s=omega,
                        design_model=model)
    bank = dk_mode_bank(res, sigma, controlled, period, reduced=reduced)
    m = res.closed_loop(reduced=reduced)
    bound = mu_upper_bound(m)
    mu = res.mu if not reduced else bound.mu
    peak = int(np.argmax(mu))
    kept = int(np.argmin(res.mu_per_step))
    info: Dict[str, InfoValue] = {
        'design_model': model, 'discretization': res.discretization, 'order': res.order,
        'reduced_order': res.reduced_order, 'reduced': reduced,
        'bank_order': bank.order, 'kept_step': kept,
        'n_steps': int(res.mu_per_step.size), 'peak_mu_full_order': float(res.peak_mu),
        'peak_mu_discrete': float(res.reduced_peak_mu_discrete if reduced
                                  else res.peak_mu_discrete),
        'reduced_peak_mu': float(res.reduced_peak_mu)}
    exact = res.reduced_peak_mu_exact if reduced else res.peak_mu_exact
    if np.isfinite(exact):  # pade only
        info['peak_mu_exact_delay'] = float(exact)
    info.update(_realization_info(res.reduced_conditioning if reduced else res.conditioning))
    forms = anti_windup_gains(bank)
    info['anti_windup'] = '/'.join(sorted(set(forms.forms) - {'none'}))
    info['anti_windup_max_pole'] = forms.max_pole
    extras = {'mu_per_step': read_only(res.mu_per_step),
              'gamma_per_step': read_only(res.gamma_per_step)}
    return MethodFields(modes=bank, lambda_s=float('nan'), lambda_rs_limit_s=float('nan'),
                        omega_rad_s=read_only(res.omega_rad_s), mu=read_only(mu),
                        mu_rs=read_only(robust_stability_mu(m)),
                        d_scales=read_only(bound.d_scales), mu_peak=float(mu[peak]),
                        mu_peak_omega_rad_s=float(res.omega_rad_s[peak]), extras=extras,
                        info=info, flags=res.flags)


def _realization_info(cond: Optional[ConditionedRealization]) -> Dict[str, InfoValue]:
    """Return the stored realization's figures: orders, cond(A) before/after, response change."""
    if cond is None:
        return {}
    return {'discrete_order_unconditioned': cond.original_order,
            'cond_a_unconditioned': cond.original_cond_a, 'cond_a': cond.cond_a,
            'realization_response_change': cond.response_change}


def _shared_scale_rs(res: FullBlockResult, theta: float, tau: float,
                     weights: Weights) -> np.ndarray:
    """Return the robust-stability curve at the design's shared scales (an upper bound)."""
    omega = res.omega_rad_s
    s = 1j * omega
    p = fopdt_response(theta, tau, s)
    w_i, w_o, w_p = weights.evaluate(s)
    sig = res.sigma[res.controlled]
    k = np.stack([controller_response(imc_parameters('pi', lam, theta, tau), omega, sg)
                  for lam, sg in zip(res.lambda_s, sig)])
    m = closed_loop_from_responses(p, k, sig[:, None], w_i, w_o, w_p)[..., :2, :2]
    scale = np.array([res.d1, res.d2])
    curve = np.linalg.svd(m * scale[:, None] / scale[None, :], compute_uv=False)[..., 0]
    curve = curve.max(axis=0)
    if np.any(~res.controlled):
        sig_u = float(res.sigma[~res.controlled].max())
        curve = np.maximum(curve, sig_u * res.d2 / res.d1 * np.abs(w_o * p))
    return np.asarray(curve)


def full_block_method(cfg: DesignConfig, theta: float, tau: float, sigma: np.ndarray,
                      controlled: np.ndarray) -> MethodFields:
    """Return the method-dependent Design fields of the full-block design (section 5.4)."""
    weights = cfg.weights
    omega = seed_scaled_grid(theta, tau, n_points=cfg.n_frequencies)
    res = full_block_design(sigma, cfg.epsilon, theta, tau, weights, controller='imc_pi',
                            omega_rad_s=omega)
    if not np.array_equal(res.controlled, controlled):
        raise ValueError('full_block: the controlled modes differ from the SVD mask '
                         f'(epsilon {cfg.epsilon} at the numerical rank tolerance)')
    sweep = mu_against_epsilon(sigma, theta, tau, weights, table=res.table)
    bank = full_block_mode_bank(res, cfg.sample_time_s)
    peak = int(np.argmax(res.mu_curve))
    n = res.omega_rad_s.size
    d_scales = np.tile([res.d1, res.d2, 1.0], (n, 1))
    info: Dict[str, InfoValue] = {
        'controller': res.controller, 'd1': float(res.d1), 'd2': float(res.d2),
        'mu_exact': float(res.mu_exact), 'uncontrolled_peak': float(res.uncontrolled_peak),
        'lambda_median_s': float(np.median(res.lambda_s)),
        'lambda_min_s': float(np.min(res.lambda_s)), 'lambda_max_s': float(np.max(res.lambda_s))}
    extras = {'lambda_per_mode_s': read_only(res.lambda_s),
              'mode_peaks': read_only(res.mode_peaks)}
    extras.update({f'sweep_{key}': read_only(getattr(sweep, key)) for key in _SWEEP})
    return MethodFields(modes=bank, lambda_s=float('nan'), lambda_rs_limit_s=float('nan'),
                        omega_rad_s=read_only(res.omega_rad_s), mu=read_only(res.mu_curve),
                        mu_rs=read_only(_shared_scale_rs(res, theta, tau, weights)),
                        d_scales=read_only(d_scales), mu_peak=float(res.mu),
                        mu_peak_omega_rad_s=float(res.omega_rad_s[peak]), extras=extras,
                        info=info)


def epsilon_sweep_of(design: Design) -> EpsilonSweep:
    """Return the mu-against-epsilon sweep stored in a full_block design's extras."""
    extras = design.extras
    arrays = {key: np.asarray(extras[f'sweep_{key}']) for key in _SWEEP}
    return EpsilonSweep(**arrays, sigma=np.asarray(design.sigma), controller='imc_pi',
                        include_uncontrolled=True)
