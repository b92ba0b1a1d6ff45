"""
The generalized plant (45) of a CD process and the standard full-MIMO H-inf design it allows.

Seed eq. (45) (row 2 corrected: ``paper_machine_model.md``) for y = p(s) P_CD u, P_CD m x n,
inputs [w_I (n), w_O (m), w_P (m), u (n)], outputs [z_I (n), z_O (m), z_P (m), y (m)]::

    G = [[ 0,      0,    0,    -W_I    ],
         [ W_O P,  0,    0,    -W_O P  ],
         [ W_P P,  W_P, -W_P,  -W_P P  ],
         [ P,      I,   -I,    -P      ]],   P = p(s) P_CD, W_x = w_x(s) I.

Realized with (q + 3) states per channel, q the order of the rational p(s): p acts on each of the
n plant inputs v = w_I - u (q n states), yp = P_CD p(s) v, y = yp + w_O - w_P, z_I = -W_I u
(n states), z_O = W_O yp and z_P = W_P y (m states each). For the square n x n plants of the
benchmark with a 3rd-order Pade: 7n states, 4n inputs and outputs (``measured_anchors.md``). The
SISO problem (49) of one mode is the case P_CD = [[sigma]] (substitution 13), which
``cd_design.dk`` uses, so there is one realization of (45)/(49) in the package.

The delay of p(s) = exp(-theta s)/(tau s + 1) is either

- a Pade approximant (``control.pade(theta, order)``), the seed's design model, or
- ``sample_time_s=T``: the exact step-invariant (ZOH) sampled plant, delay theta/T samples (a
  fractional remainder handled by the modified z-transform), mapped to the continuous w-plane by
  the inverse Tustin transform z = (1 + s T/2)/(1 - s T/2). A continuous H-inf design on that
  rational model, mapped back by Tustin (no pre-warping), is a discrete-time design with the exact
  delay; the weights keep their continuous form at the warped frequency nu = (2/T) tan(omega T/2).

:func:`scaled_plant` wraps fitted D-scales around the SISO plant (the DK-iteration's K-step
plant); :func:`lft_response` is F_l(G, K) on a frequency grid. Times in seconds, s in rad/s.
"""

from typing import Optional, Union

from cd_core.fopdt import SampledFopdt
from cd_core.lti import Abcd, Lti, ss_response
from cd_core.weights import LeadLagWeight, Weights
from cd_design.dfit import DFit
import control as ct
import numpy as np
from numpy.typing import ArrayLike

__all__ = ['discrete_fopdt', 'generalized_plant', 'lft_response', 'plant_dynamics',
           'scaled_plant', 'siso_generalized_plant', 'tustin_to_continuous']


def lft_response(g: ct.StateSpace, k: Union[Lti, Abcd], s: np.ndarray) -> np.ndarray:
    """
    Return F_l(G, K)(s) = G11 + G12 K (I - G22 K)^-1 G21, shape (N, nz, nw).

    The control inputs and measurements are the last ``K`` outputs/inputs of G (u = K y). G is
    continuous (or the w-plane image of a sampled plant), so a discrete K is refused.
    """
    system = (k if isinstance(k, Lti) else Lti(*k)).require_continuous('K of F_l(G, K)')
    gs = ss_response(g.A, g.B, g.C, g.D, s)
    ks = system.at(s)
    ncon, nmeas = ks.shape[1], ks.shape[2]
    g11, g12 = gs[:, :-nmeas, :-ncon], gs[:, :-nmeas, -ncon:]
    g21, g22 = gs[:, -nmeas:, :-ncon], gs[:, -nmeas:, -ncon:]
    inner = np.linalg.solve(np.eye(ncon) - ks @ g22, ks)
    return g11 + g12 @ inner @ g21


def discrete_fopdt(theta_s: float, tau_s: float, sample_time_s: float,
                   gain: float = 1.0) -> Lti:
    """
    Return the exact ZOH model of gain exp(-theta s)/(tau s + 1) at T = ``sample_time_s``.

    A discrete :class:`Lti` (dt = T) of the one modified z-transform,
    :class:`cd_core.fopdt.SampledFopdt`: theta = (d + f) T, y[k+1] = a y[k] + gain (b0 u[k-d]
    + b1 u[k-d-1]). States: y, then u[k-1] .. u[k-d-1] (d + 2 states; for theta = 6 T:
    y[k+1] = a y[k] + (1 - a) u[k-6]).
    """
    fopdt = SampledFopdt.from_continuous(theta_s, tau_s, sample_time_s)
    whole = fopdt.delay
    b0, b1 = gain * fopdt.b0, gain * fopdt.b1
    n = whole + 2
    a = np.zeros((n, n))
    b = np.zeros((n, 1))
    a[0, 0] = fopdt.pole
    for j in range(1, n - 1):
        a[j + 1, j] = 1.0
    if whole == 0:
        b[0, 0], a[0, 1] = b0, b1
        b[1, 0] = 1.0
    else:
        b[1, 0] = 1.0
        a[0, whole], a[0, whole + 1] = b0, b1
    c = np.zeros((1, n))
    c[0, 0] = 1.0
    return Lti(a, b, c, np.zeros((1, 1)), dt=float(sample_time_s))


def tustin_to_continuous(system: Lti) -> Lti:
    """
    Return the w-plane system of a discrete one under z = (1 + s T/2)/(1 - s T/2), T = dt.

    With alpha = 2/T and F = (I + A)^-1: A_w = alpha F (A - I), B_w = sqrt(2 alpha) F B,
    C_w = sqrt(2 alpha) C F, D_w = D - C F B. Needs no pole at z = -1. The inverse map is
    ``control.c2d(sys, T, 'tustin')``. A continuous system is refused.
    """
    a, b, c, d = system.require_discrete(what='the Tustin pre-image')
    alpha = 2.0 / system.dt
    f = np.linalg.inv(np.eye(a.shape[0]) + a)
    root = np.sqrt(2.0 * alpha)
    return Lti(alpha * f @ (a - np.eye(a.shape[0])), root * f @ b, root * c @ f,
               d - c @ f @ b)


def plant_dynamics(theta_s: float, tau_s: float, pade_order: int = 3,
                   sample_time_s: Optional[float] = None) -> ct.StateSpace:
    """
    Return the rational unit-gain p(s) of the design model (see the module docstring).

    ``sample_time_s=None``: pade(theta, pade_order) / (tau s + 1) (pade_order + 1 states).
    Otherwise the w-plane image of the exact sampled plant (theta/T + 2 states).
    """
    if sample_time_s is not None:
        return ct.ss(*tustin_to_continuous(discrete_fopdt(theta_s, tau_s, sample_time_s)))
    lag = ct.ss(ct.tf([1.0], [float(tau_s), 1.0]))
    if theta_s == 0 or pade_order == 0:
        return lag
    num, den = ct.pade(float(theta_s), int(pade_order))
    return ct.series(ct.ss(ct.tf(num, den)), lag)


def _weight_abcd(weight: LeadLagWeight, channels: int) -> Abcd:
    """Return w(s) I_channels as (A, B, C, D) from a first-order ``LeadLagWeight``."""
    (n1, n0), (d1, d0) = weight.num_den()
    eye = np.eye(channels)
    pole, hf = -d0 / d1, n1 / d1
    # w = hf + (n0 - hf d0) / (d1 s + d0) = hf + r / (s - pole) with r = (n0 - hf d0) / d1
    return pole * eye, eye, ((n0 - hf * d0) / d1) * eye, hf * eye


def generalized_plant(p_cd: ArrayLike, theta_s: float, tau_s: float, weights: Weights,
                      pade_order: int = 3,
                      sample_time_s: Optional[float] = None) -> ct.StateSpace:
    """
    Return the generalized plant (45) of y = p(s) P_CD u as a state-space system.

    Parameters
    ----------
    p_cd : array_like
        The m x n interaction matrix (a 1 x 1 [[sigma]] gives the SISO problem 49).
    theta_s, tau_s : float
        Dead time and time constant of p(s), eq. (28), seconds.
    weights : Weights
        w_I, w_O, w_P of eq. (46)-(48).
    pade_order : int
        Order of the delay's Pade approximant (ignored when ``sample_time_s`` is given).
    sample_time_s : float, optional
        Use the w-plane image of the exact sampled plant instead (discrete-time design).

    Returns
    -------
    control.StateSpace
        (q + 3) n + ... states: q n for p(s), n for W_I, m each for W_O and W_P;
        inputs [w_I, w_O, w_P, u] (n + 2m + n), outputs [z_I, z_O, z_P, y] (n + 3m).

    """
    p_cd = np.atleast_2d(np.asarray(p_cd, dtype=float))
    m, n = p_cd.shape
    dyn = plant_dynamics(theta_s, tau_s, pade_order, sample_time_s)
    ap, bp, cp, dp = (np.asarray(x, float) for x in (dyn.A, dyn.B, dyn.C, dyn.D))
    eye_n, eye_m = np.eye(n), np.eye(m)
    # p(s) on each of the n plant inputs v = w_I - u; yp = P_CD (C x + D v).
    a1, b1 = np.kron(eye_n, ap), np.kron(eye_n, bp)
    c1, d1 = p_cd @ np.kron(eye_n, cp), p_cd * float(dp[0, 0])
    nw = n + 2 * m + n
    sel_wi = np.zeros((n, nw))
    sel_wi[:, :n] = eye_n
    sel_u = np.zeros((n, nw))
    sel_u[:, n + 2 * m:] = eye_n
    meas = np.zeros((m, nw))
    meas[:, n:n + m], meas[:, n + m:n + 2 * m] = eye_m, -eye_m
    v_in = sel_wi - sel_u
    yp_c, yp_d = c1, d1 @ v_in
    y_c, y_d = yp_c, yp_d + meas
    wi, wo, wp = (_weight_abcd(w, k) for w, k in ((weights.w_i, n), (weights.w_o, m),
                                                  (weights.w_p, m)))
    # Weight states driven by -u, yp and y respectively.
    blocks = [(wi, np.zeros((n, a1.shape[0])), -sel_u), (wo, yp_c, yp_d), (wp, y_c, y_d)]
    nx = a1.shape[0] + n + 2 * m
    a = np.zeros((nx, nx))
    b = np.zeros((nx, nw))
    c = np.zeros((n + 3 * m, nx))
    d = np.zeros((n + 3 * m, nw))
    q = a1.shape[0]
    a[:q, :q], b[:q] = a1, b1 @ v_in
    row, col = 0, q
    for (wa, wb, wc, wd), in_c, in_d in blocks:
        k = wa.shape[0]
        a[col:col + k, col:col + k] = wa
        a[col:col + k, :q] = wb @ in_c
        b[col:col + k] = wb @ in_d
        c[row:row + k, col:col + k] = wc
        c[row:row + k, :q] = wd @ in_c
        d[row:row + k] = wd @ in_d
        row, col = row + k, col + k
    c[row:, :q], d[row:] = y_c, y_d
    return ct.ss(a, b, c, d)


def siso_generalized_plant(theta_s: float, tau_s: float, weights: Weights, sigma: float = 1.0,
                           pade_order: int = 3,
                           sample_time_s: Optional[float] = None) -> ct.StateSpace:
    """Return the generalized plant (49) of one mode, inputs [w_I, w_O, w_P, u], 7 states."""
    return generalized_plant([[sigma]], theta_s, tau_s, weights, pade_order, sample_time_s)


def _fit_ss(fit: Optional[DFit], inverse: bool) -> ct.StateSpace:
    """Return d(s) or 1/d(s) as a state-space system (1 for ``None``)."""
    if fit is None:
        return ct.ss([], [], [], [[1.0]])
    return ct.ss(*fit.state_space(inverse))


def scaled_plant(g: ct.StateSpace, d1: Optional[DFit], d2: Optional[DFit]) -> ct.StateSpace:
    """Return diag(d1, d2, 1, 1) G diag(1/d1, 1/d2, 1, 1) of a SISO plant (49); None: d = 1."""
    one = ct.ss([], [], [], [[1.0]])
    left = ct.append(_fit_ss(d1, False), _fit_ss(d2, False), one, one)
    right = ct.append(_fit_ss(d1, True), _fit_ss(d2, True), one, one)
    return ct.series(right, g, left)
