"""
Full-order robust mode controller by DK-iteration on one SISO problem, seed section 5.2.

``method: dk_full_order``. With repeated-scalar input and output uncertainty the conditions of
Theorem 5 hold, so the whole 650 x 130 design reduces to ONE SISO mu-synthesis, eq. (49), for the
mode sigma = 1; every other mode gets k_i(s) = k_1(s) sigma_1 / sigma_i, eq. (25) (with sigma_1
= 1: k_i = k / sigma_i). Why: M_i (``cd_design.mu``) depends on sigma_i and k_i only through the
loop L = sigma_i p k_i, except for the factors sigma_i in column 1 and 1/sigma_i in row 1, which
are the D-scaling diag(1/sigma_i, 1, 1) M diag(sigma_i, 1, 1), invisible to mu (proof of
Theorem 5, eq. 106-113). ``test/test_design_dk.py`` checks it numerically.

The generalized plant (49), inputs [w_I, w_O, w_P, u], outputs [z_I, z_O, z_P, y]::

    G = [[ 0,       0,    0,    -w_I      ],
         [ w_O P,   0,    0,    -w_O P    ],      (eq. 45 row 2 corrected, model note)
         [ w_P P,   w_P, -w_P,  -w_P P    ],
         [ P,       1,   -1,    -P        ]]

with P = sigma p(s) and the delay of p(s) = exp(-theta s)/(tau s + 1) a Pade approximant
(``control.pade(theta, 3)``): ``cd_design.generalized_plant.generalized_plant`` with P_CD = [[1]],
7 states. F_l(G, K) (u = K y; K acts on target - measured, the package's sign) is exactly M_i of
``cd_design.mu`` (checked to 1e-8 in the tests).

K-step: ``cd_design.hinf.hinf_synthesis`` (sb10ad bisection from the bracket
1.05 ||D F_l(G, K_prev) D^-1||_inf, then the controller at 1.001 gamma_opt) on the D-scaled plant
diag(d1, d2, 1, 1) G diag(1/d1, 1/d2, 1, 1); step 0 has D = I and the IMC-PI at
lambda = 2 theta + tau as its bracket. D-step: the optimal D-scales at every frequency
(``mu_upper_bound``), fitted by ``cd_design.dfit`` (order <= 3, stable, minimum phase), weighted
by (mu/peak)^4 + 1e-3 so the fit is tight where mu is near its peak. Stop when the peak mu falls
by less than 1e-3 (relative) or after 10 K-steps; the best step is kept.

The discrete controllers (``discrete``, ``reduced_discrete``) are stored minimal and balanced by
:func:`cd_design.realization.conditioned_realization` (cond(A) about 1e6 instead of 1e20, the
response changed by about 1e-6, the sampled mu unchanged to 1e-5). Nothing falls back silently:
a K-step controller from the bisection's end, a bracket norm that is not finite and an automatic
reduction that keeps the full order are each a flag (``DkResult.flags``) and a RuntimeWarning; a
requested reduced order with an unstable loop is a ValueError.

mu is reported three ways: with the design model (the Pade; what the seed's mu-toolbox
computed), with the exact delay, and for the discrete controller in the loop with the exact
sampled plant (the delay then exactly theta/T samples; weights at j omega, omega below the
Nyquist frequency). The H-inf controller flattens mu up to the highest frequencies, where a
3rd-order Pade's phase is wrong (error > 60 deg above ~3 rad/min, which weights of 1 at high
frequency do not cover), so the exact-delay and the sampled mu are higher than the design mu
(about 1.46 and 1.33 against 0.94 for the paper's problem).
``design_model='sampled'`` removes that gap: the same DK-iteration on the w-plane image of the
exact sampled plant (``generalized_plant.plant_dynamics``), the controller mapped back by Tustin
(exact: the inverse of the w-plane map), is a discrete-time mu-synthesis with the exact delay
(mu about 0.965 for the sampled loop at T = 20 s). This is the design to run on the machine.

The discrete-time helpers (the grids, the balanced truncation, the discretization and why
it is ``zoh`` for the ``pade`` controller, the sampled loop's poles and mu) are in
:mod:`cd_design.dk_discrete`. Times in seconds, s in rad/s.
"""

from dataclasses import dataclass, field
import time
from typing import Dict, List, NamedTuple, Optional, Tuple, Union
import warnings

from cd_core.lti import Lti
from cd_core.lti_bank import SisoBank
from cd_core.weights import Weights
from cd_design.dfit import DFit, fit_d_scale
from cd_design.dk_discrete import choose_reduction, conditioned_discrete, crossover_frequency
from cd_design.dk_discrete import design_grid, discrete_mu, discretize_controller
from cd_design.dk_discrete import dk_frequency_grid
from cd_design.generalized_plant import lft_response, scaled_plant
from cd_design.generalized_plant import siso_generalized_plant
from cd_design.hinf import hinf_synthesis
from cd_design.mu import closed_loop_from_responses, fopdt_response
from cd_design.mu import mu_upper_bound, MuUpperBound
from cd_design.norms import hinf_norm
from cd_design.realization import conditioned_realization, ConditionedRealization
from cd_design.siso import scaled_mode_bank
import control as ct
import numpy as np

__all__ = ['DkResult', 'dk_full_order', 'dk_mode_bank']


@dataclass(frozen=True, eq=False)
class DkResult:
    """
    The DK-iteration design of section 5.2 for sigma = 1 (mode i uses k / sigma_i, eq. 25).

    Attributes
    ----------
    controller : Lti
        Continuous k(s), s in rad/s (the w-plane controller for ``sampled``), input
        target - measured, positive gain.
    discrete : Lti
        Discrete k (dt = ``sample_time_s``) by ``discretization``, stored minimal and balanced
        (``conditioning``).
    mu_per_step, gamma_per_step : numpy.ndarray
        Peak design-model mu and gamma of each K-step; step 0 has D = I.
    omega_rad_s, mu : numpy.ndarray
        The final design-model mu curve (for ``sampled``: omega below Nyquist).
    mu_exact : numpy.ndarray
        mu with the exact delay exp(-theta s) and the continuous k (``pade`` only, else NaN).
    peak_mu, peak_mu_exact, peak_mu_discrete : float
        Peaks: design model; exact delay; discrete controller with the exact sampled plant.
    order, reduced_order : int
        States of k and of its balanced truncation ``reduced`` (discretized: ``reduced_discrete``).
    reduced_peak_mu, reduced_peak_mu_exact, reduced_peak_mu_discrete : float
        The same three peaks for the reduced controller.
    d_fits : list of tuple
        (d1, d2) DFit of each D-step.
    timings : dict
        Seconds: ``k_steps`` and ``d_steps`` (lists), ``reduction``, ``total``.
    conditioning, reduced_conditioning : ConditionedRealization
        What :func:`cd_design.realization.conditioned_realization` did to ``discrete`` and
        ``reduced_discrete`` (stored minimal and balanced, cond(A) about 1e6 instead of 1e20):
        orders, cond(A) before and after, the largest relative change of the response.
    flags : tuple of str
        Every place where the design did not do what was asked (each also warned about): a
        K-step's H-inf controller from the bisection's end, a bracket that was not finite, an
        automatic reduction that found no stable order within the tolerance. Empty when none.

    """

    controller: Lti
    discrete: Lti
    sample_time_s: float
    discretization: str
    design_model: str
    mu_per_step: np.ndarray
    gamma_per_step: np.ndarray
    omega_rad_s: np.ndarray
    mu: np.ndarray
    mu_exact: np.ndarray
    peak_mu: float
    peak_mu_exact: float
    peak_mu_discrete: float
    order: int
    reduced: Lti
    reduced_discrete: Lti
    reduced_order: int
    reduced_peak_mu: float
    reduced_peak_mu_exact: float
    reduced_peak_mu_discrete: float
    theta_s: float
    tau_s: float
    pade_order: int
    prewarp_rad_s: Optional[float] = None
    d_fits: List[Tuple[DFit, DFit]] = field(default_factory=list)
    timings: Dict[str, Union[float, List[float]]] = field(default_factory=dict)
    weights: Optional[Weights] = None
    conditioning: Optional[ConditionedRealization] = None
    reduced_conditioning: Optional[ConditionedRealization] = None
    flags: Tuple[str, ...] = ()

    def closed_loop(self, reduced: bool = False) -> np.ndarray:
        """Return M(j omega) (N, 3, 3) of the design model on ``omega_rad_s`` (for mu_rs, D)."""
        if self.weights is None:
            raise ValueError('this DkResult carries no weights: its closed loop is unknown')
        g = siso_generalized_plant(self.theta_s, self.tau_s, self.weights, 1.0, self.pade_order,
                                   self.sample_time_s if self.design_model == 'sampled' else None)
        s = design_grid(self.omega_rad_s, self.design_model, self.sample_time_s)[1]
        return lft_response(g, self.reduced if reduced else self.controller, s)


class _Evaluator:
    """mu curves of a controller on the design model, with the exact delay, and discretized."""

    def __init__(self, g: ct.StateSpace, theta_s: float, tau_s: float, weights: Weights,
                 omega: np.ndarray, design_model: str, period: float) -> None:
        self.g, self.theta, self.tau, self.weights = g, theta_s, tau_s, weights
        self.full_omega, self.model, self.period = omega, design_model, period
        self.omega, self.s = design_grid(omega, design_model, period)

    def design(self, k: Lti) -> MuUpperBound:
        """Return the MuUpperBound of F_l(G, K) on the design grid."""
        return mu_upper_bound(lft_response(self.g, k, self.s))

    def exact(self, k: Lti) -> np.ndarray:
        """Return mu with the exact delay (continuous designs only)."""
        if self.model != 'pade':
            return np.full(self.omega.shape, np.nan)
        p = fopdt_response(self.theta, self.tau, self.s)
        m = closed_loop_from_responses(p, k.at(self.s)[:, 0, 0], 1.0,
                                       *self.weights.evaluate(self.s))
        return mu_upper_bound(m).mu

    def discrete(self, kd: Lti) -> float:
        """Return the peak mu of the sampled loop."""
        return float(np.max(discrete_mu(kd, self.theta, self.tau, self.weights, self.period,
                                        self.full_omega)[1]))


class _Step(NamedTuple):
    """One K-step of the DK-iteration: its peak mu, gamma, controller and mu curve."""

    peak: float
    gamma: float
    controller: Lti
    mu: np.ndarray


class _Iteration(NamedTuple):
    """The K-steps, D-fits and timings of one DK-iteration."""

    steps: List[_Step]
    fits: List[Tuple[DFit, DFit]]
    k_times: List[float]
    d_times: List[float]
    flags: List[str]


def _iterate(g: ct.StateSpace, ev: _Evaluator, theta_s: float, tau_s: float, d_order: int,
             max_steps: int, rel_tol: float, suboptimality: float) -> _Iteration:
    """Run the K- and D-steps until mu stalls or ``max_steps`` K-steps (module docstring)."""
    # Step 0 (D = I): any stabilizing controller bounds gamma; the IMC-PI at lambda = 2 theta is.
    lam = 2.0 * theta_s + tau_s
    bound = hinf_norm(g, Lti(np.zeros((1, 1)), np.ones((1, 1)), np.array([[1.0 / lam]]),
                             np.array([[tau_s / lam]])))
    run = _Iteration([], [], [], [], [])
    d1: Optional[DFit] = None
    d2: Optional[DFit] = None
    for step in range(max(int(max_steps), 1)):
        gs = scaled_plant(g, d1, d2)
        if run.steps:
            bound = hinf_norm(gs, run.steps[-1].controller)
        if not np.isfinite(bound):
            bound = _unbounded(run, step)
        syn = hinf_synthesis(gs, 1.05 * bound, suboptimality=suboptimality)
        if syn.fallback:
            run.flags.append(f'k_step_{step}: {syn.fallback}')
        run.k_times.append(syn.seconds)
        t0 = time.perf_counter()
        ub = ev.design(syn.controller)
        run.steps.append(_Step(float(ub.mu.max()), syn.gamma, syn.controller, ub.mu))
        steps = run.steps
        converged = len(steps) > 1 and steps[-2].peak - steps[-1].peak < rel_tol * steps[-2].peak
        if converged or step == max_steps - 1:
            run.d_times.append(time.perf_counter() - t0)
            break
        weight = (ub.mu / ub.mu.max()) ** 4 + 1e-3
        # Fitted at |s|: omega, or the w-plane frequency nu for the sampled model.
        d1 = fit_d_scale(np.abs(ev.s), ub.d_scales[:, 0], d_order, weight)
        d2 = fit_d_scale(np.abs(ev.s), ub.d_scales[:, 1], d_order, weight)
        run.fits.append((d1, d2))
        run.d_times.append(time.perf_counter() - t0)
    return run


def _unbounded(run: _Iteration, step: int) -> float:
    """Flag and warn that K-step ``step`` has no finite bracket; return where to start instead."""
    start = run.steps[-1].gamma if run.steps else 1.0
    what = ('the controller of the previous K-step does not stabilize the newly scaled plant'
            if run.steps else 'the IMC-PI at lambda = 2 theta + tau does not stabilize it')
    flag = (f'k_step_{step}: the H-inf norm of the bracket is not finite ({what}); the '
            f'bisection starts from gamma = {1.05 * start:.6g} and doubles until admissible')
    warnings.warn(f'dk_full_order: {flag}', RuntimeWarning, stacklevel=3)
    run.flags.append(flag)
    return start


def dk_full_order(theta_s: float, tau_s: float, weights: Weights, sample_time_s: float = 20.0,
                  d_order: int = 3, max_steps: int = 10, rel_tol: float = 1e-3,
                  omega_rad_s: Optional[np.ndarray] = None, pade_order: int = 3,
                  design_model: str = 'pade', suboptimality: float = 0.001,
                  reduced_order: Optional[int] = None, reduction_tolerance: float = 0.01,
                  discretization: str = 'zoh') -> DkResult:
    """
    Run the DK-iteration of section 5.2 on the SISO problem (49) with sigma = 1.

    Parameters
    ----------
    theta_s, tau_s : float
        Dead time and time constant of p(s), eq. (28), seconds.
    weights : Weights
        w_I, w_O, w_P of eq. (46)-(48).
    sample_time_s : float
        Controller sample time T, seconds.
    d_order : int
        Largest order of the fitted D-scales d1(s), d2(s) (the seed: 3).
    max_steps, rel_tol : int, float
        At most ``max_steps`` K-steps, the first with D = I; stop when the peak mu falls by less
        than ``rel_tol`` (relative) from one step to the next.
    omega_rad_s : array_like, optional
        Grid of the D-steps and mu curves; default :func:`dk_frequency_grid` with 400 points
        (it follows theta, tau and, for ``sampled``, pi / T).
    pade_order : int
        Order of the delay's Pade approximant (``pade`` model).
    design_model : str
        ``pade`` (the seed) or ``sampled`` (exact sampled plant at T, Tustin controller).
    suboptimality : float
        Each K-step's controller is built at (1 + suboptimality) gamma_opt.
    reduced_order : int, optional
        Order of the balanced truncation; default the smallest whose design peak mu is within
        ``reduction_tolerance`` of the full order's, with a stable loop (if none is, the full
        order, flagged). A given order whose loop is unstable is refused (ValueError).
    reduction_tolerance : float
        Relative mu loss allowed by the automatic choice of ``reduced_order``.
    discretization : str
        ``pade`` model only: ``zoh`` (default) or ``tustin`` (pre-warped at the gain crossover).

    """
    t_start = time.perf_counter()
    sampled = design_model == 'sampled'
    omega = (dk_frequency_grid(design_model, 400, sample_time_s, theta_s, tau_s)
             if omega_rad_s is None else np.asarray(omega_rad_s, float))
    g = siso_generalized_plant(theta_s, tau_s, weights, 1.0, pade_order,
                               sample_time_s if sampled else None)
    ev = _Evaluator(g, theta_s, tau_s, weights, omega, design_model, sample_time_s)
    run = _iterate(g, ev, theta_s, tau_s, d_order, max_steps, rel_tol, suboptimality)
    best = min(run.steps, key=lambda st: st.peak)
    k, mu = best.controller, best.mu
    t0 = time.perf_counter()
    red, red_mu = choose_reduction(k, g, lambda kr: float(ev.design(kr).mu.max()),
                                   reduced_order, reduction_tolerance, mu.max(), run.flags)
    t_red = time.perf_counter() - t0
    method = 'tustin' if sampled else discretization
    tustin_pade = method == 'tustin' and not sampled
    prewarp = crossover_frequency(k, tau_s, omega) if tustin_pade else None
    cond = conditioned_discrete(k, sample_time_s, method, prewarp, run.flags, 'discrete')
    red_cond = conditioned_discrete(red, sample_time_s, method, prewarp, run.flags,
                                    'reduced_discrete')
    kd, red_d = cond.system, red_cond.system
    mu_exact, red_exact = ev.exact(k), ev.exact(red)
    return DkResult(
        controller=k, discrete=kd, sample_time_s=float(sample_time_s), discretization=method,
        design_model=design_model, mu_per_step=np.array([st.peak for st in run.steps]),
        gamma_per_step=np.array([st.gamma for st in run.steps]), omega_rad_s=ev.omega, mu=mu,
        mu_exact=mu_exact, peak_mu=float(mu.max()), peak_mu_exact=float(np.max(mu_exact)),
        peak_mu_discrete=ev.discrete(kd), order=k.order, reduced=red,
        reduced_discrete=red_d, reduced_order=red.order, reduced_peak_mu=red_mu,
        reduced_peak_mu_exact=float(np.max(red_exact)),
        reduced_peak_mu_discrete=ev.discrete(red_d), theta_s=float(theta_s),
        tau_s=float(tau_s), pade_order=int(pade_order), prewarp_rad_s=prewarp, d_fits=run.fits,
        weights=weights, conditioning=cond, reduced_conditioning=red_cond,
        flags=tuple(run.flags),
        timings={'k_steps': run.k_times, 'd_steps': run.d_times, 'reduction': t_red,
                 'total': time.perf_counter() - t_start})


def dk_mode_bank(result: DkResult, sigma: np.ndarray, controlled: np.ndarray,
                 sample_time_s: Optional[float] = None, reduced: bool = False) -> SisoBank:
    """
    Return every mode's discrete controller, k_i = k / sigma_i by eq. (25), as a SisoBank.

    Parameters
    ----------
    result : DkResult
        The sigma = 1 design.
    sigma : array_like
        Singular values, shape (r,).
    controlled : array_like
        Boolean mask (r,); uncontrolled modes get all-zero rows (output 0).
    sample_time_s : float, optional
        T in seconds; default the result's. Another T re-discretizes the continuous ``pade``
        controller (a ``sampled`` design is valid only at its own T).
    reduced : bool
        Use the balanced truncation instead of the full-order controller.

    """
    period = result.sample_time_s if sample_time_s is None else float(sample_time_s)
    kd = result.reduced_discrete if reduced else result.discrete
    if period != result.sample_time_s:
        if result.design_model == 'sampled':
            raise ValueError(f'a sampled design is for T = {result.sample_time_s} s only')
        kd = conditioned_realization(discretize_controller(
            result.reduced if reduced else result.controller, period, result.discretization,
            result.prewarp_rad_s)).system
    a, b, c, d = kd.require_discrete(period, 'the DK mode controller')
    return scaled_mode_bank(a, b[:, 0], c[0], float(d[0, 0]), sigma, controlled, period)
