"""
Steady-state performance prediction: where a controller settles under its limits.

Everything is in the scaled coordinates of :mod:`cd_design.stacked`: x = W_u u, G_s = W_y G
W_u^-1 = U S V^T, and a profile y measured with the actuators at u0 gives the disturbance
d = y - G u0 and the scaled error e(x) = W_y (t - d) - G_s x = b - G_s x. C is the set of
:class:`cd_core.limits.ActuatorLimits` (range and bends; the move limit does not bind at a
fixed point, where u = u_prev). U_c, S_c, V_c are the controlled modes (sigma_i > epsilon).

SVD controller (:mod:`cd_control.svd.controller`). Per mode v_i = b_i + C_i x_i + D_i e_i with
IMC gains D_i = D / s_i (eq. 25); the realized modes v_r = V^T (u_real - u_perp) condition the
state, e_r = e + (v_r - v) / D_i (Hanus). A fixed point has a stationary integrator, e_r = 0,
so the request is w = u + V_c D_c U_c^T e (uncontrolled modes request where they are) and the
limits return u itself: u = Pi(w). Then

- Euclidean projection (clipping, :class:`cd_core.limits.ActuatorLimits` and the box):
  V_c D_c U_c^T e is in the normal cone of C at u. With D_c = D S_c^-1 it is D V_c (z* - V_c^T
  u), z* = S_c^-1 U_c^T b: the KKT condition of min_C ||V_c^T x - z*||^2, the projection of the
  huge least-squares solution onto the limits in ACTUATOR space.
- Projection in the metric H = V_c diag(s_i / D_i) V_c^T + mu V_perp V_perp^T
  (:mod:`cd_control.svd.constraints`): H V_c D_c U_c^T e = V_c S_c U_c^T e = G_c^T e is
  in the normal cone: the KKT condition of min_C ||U_c^T (b - G_s x)||^2, the constrained least
  squares in PROFILE space. With all modes that is what the constrained MPC settles at.
- Neither depends on lambda, tau or D: IMC scales every mode's gain by the same factor.

Both objectives are flat along the uncontrolled modes V_perp (epsilon > 0); the loop moves
those only through the projection, so the prediction takes, among the minimisers, the one
nearest the start in V_perp: a tie-break delta ||V_perp^T (x - x0)||^2, delta 1e-6 relative.
The loop ends at another minimiser (the projection moves V_perp on its way there), but along
the minimisers the profile hardly changes (those directions have sigma_i <= epsilon): on the
two-beam case at epsilon 5, 10, 20 % of sigma_max the loop's 2-sigma ends within 0.3 % of the
predicted one, its setpoints up to 31 % (clipping) and 8 % (mode space) of a range apart, after
20,000 samples. At 20 % the loop creeps there,
through the projection only: at lambda 60 s it needs 1,100 samples (mode space) and 6,300
(clipping) to come within 2 % (``bench/epsilon_convergence.py``); the time scales with lambda.

The constrained CD-MPC (:mod:`cd_control.mpc.controller`) with Hu = 1 settles, once u = u_prev, at
the
minimiser over C of ||C (G_s x - b)||^2 + picketing ||D2 x||^2 (its move term vanishes there;
C removes each measurement's on-sheet mean when it is ``mean_free``, else C = I); here in the
same scaled coordinates. Each prediction is one QP through
:func:`cd_core.qp.make_qp_solver` (daqp), not a simulation; a QP not solved raises
its status (QpError).
"""

from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

from cd_control.mpc.controller import centred_on_sheets
from cd_core.limits import block_differences
from cd_core.metrics import two_sigma
from cd_core.model import CdModel
from cd_core.qp import make_qp_solver
from cd_design.stacked import StackedProblem
from cd_design.svd import plant_svd, PlantSvd
import numpy as np

__all__ = ['Prediction', 'STRATEGIES', 'best_epsilon', 'disturbance_rhs', 'epsilon_candidates',
           'predict', 'weighted_two_sigma']

#: Controllers whose steady state :func:`predict` computes.
STRATEGIES = ('svd_clipping', 'svd_constrained', 'mpc')
_TIE_BREAK = 1e-6
_MPC_REGULARIZATION = 1e-10


@dataclass(frozen=True, eq=False)
class Prediction:
    """
    A predicted steady state, in actuator and measurement units.

    Attributes
    ----------
    strategy : str
        One of :data:`STRATEGIES`.
    setpoints : numpy.ndarray
        The actuator positions the loop settles at (n,).
    profile : numpy.ndarray
        The profile there, d + G u (m,).
    at_limit : numpy.ndarray
        Zones at a range limit (n,).
    n_controlled : int
        Modes the SVD controller controls (all for the MPC).
    iterations : int
        QP iterations.

    """

    strategy: str
    setpoints: np.ndarray
    profile: np.ndarray
    at_limit: np.ndarray
    n_controlled: int
    iterations: int


def disturbance_rhs(problem: StackedProblem, profile: np.ndarray,
                    positions: np.ndarray) -> np.ndarray:
    """
    Return b = W_y (t - d) with d = y - G u0 (scaled, m,); off-sheet bins may be NaN.

    Raises
    ------
    ValueError
        When the profile or positions have the wrong length, positions are not finite, or an
        on-sheet bin of the profile is missing (NaN/Inf).

    """
    profile = np.asarray(profile, dtype=float)
    positions = np.asarray(positions, dtype=float)
    m, n = problem.gain.shape
    if profile.shape != (m,) or positions.shape != (n,) or not np.all(np.isfinite(positions)):
        raise ValueError(f'profile must have {m} values and positions {n} finite values, got '
                         f'{profile.shape} and {positions.shape}')
    missing = ~np.isfinite(profile) & (problem.output_scale > 0)
    if np.any(missing):
        raise ValueError(f'the profile has {int(np.count_nonzero(missing))} missing (NaN/Inf) '
                         'bins on the sheet; the prediction needs every on-sheet bin')
    disturbance = np.where(np.isfinite(profile), profile, 0.0) - problem.gain @ positions
    return problem.output_scale * (problem.target - disturbance)


def _objective(problem: StackedProblem, svd: PlantSvd, strategy: str, b: np.ndarray,
               x0: np.ndarray, controlled: np.ndarray, picketing: float,
               sheets: Optional[Sequence[np.ndarray]] = None):
    """Return (H, f) of 0.5 x^T H x + f^T x for a strategy (module docstring)."""
    u_c, s_c, v_c = svd.u[:, controlled], svd.sigma[controlled], svd.v[:, controlled]
    n = x0.size
    if strategy == 'mpc':
        g_s, b = centred_on_sheets(problem.scaled_gain, sheets), centred_on_sheets(b, sheets)
        d2 = block_differences(problem.limits.sizes)
        delta = _MPC_REGULARIZATION * float(svd.sigma[0]) ** 2  # only for a rank-deficient G
        hessian = g_s.T @ g_s + picketing * (d2.T @ d2).toarray() + delta * np.eye(n)
        return hessian, -(g_s.T @ b + delta * x0)
    if strategy == 'svd_clipping':
        weights, linear = np.ones(s_c.size), (u_c.T @ b) / s_c
    else:
        weights, linear = s_c ** 2, s_c * (u_c.T @ b)
    delta = _TIE_BREAK * float(np.max(weights))
    perp = np.eye(n) - v_c @ v_c.T
    hessian = (v_c * weights) @ v_c.T + delta * perp
    return 0.5 * (hessian + hessian.T), -(v_c @ linear + delta * (perp @ x0))


def predict(problem: StackedProblem, profile: np.ndarray, positions: np.ndarray,
            strategy: str = 'svd_constrained', epsilon: float = 0.0,
            picketing: float = 0.0, held: Optional[np.ndarray] = None,
            sheets: Optional[Sequence[np.ndarray]] = None) -> Prediction:
    """
    Return the steady state a controller settles at from a measured profile, by one QP.

    Parameters
    ----------
    problem : StackedProblem
        The scaled stacked problem (:func:`cd_design.stacked.stacked_problem`).
    profile : numpy.ndarray
        The measured profile (m,), measurement units, with the actuators at ``positions``.
    positions : numpy.ndarray
        The actuator positions u0 (n,), actuator units (absolute, inside the range).
    strategy : str
        ``svd_clipping`` (the Euclidean limits), ``svd_constrained`` (the projection in
        the scaled mode space) or ``mpc`` (the constrained CD-MPC).
    epsilon : float
        SVD controllers: modes with sigma_i > epsilon (units of G_s) are controlled.
    picketing : float
        MPC: the weight p of ||D2 x||^2 relative to q s1 (scaled units).
    held : numpy.ndarray, optional
        Zones off control (n,), kept at ``positions``; the SVD controllers then decouple the
        plant without them (the SVD of G_s with their columns zero), as svd_controller does.
    sheets : sequence of numpy.ndarray, optional
        MPC: each measurement's on-sheet bins; given, the cost weighs each profile about its
        mean (the MPC's ``mean_free``), as the 2-sigma does.

    Raises
    ------
    ValueError
        For a bad strategy, sizes, epsilon, or a QP the solver did not solve (QpError).

    """
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy '{strategy}' is unknown (one of {', '.join(STRATEGIES)})")
    if sheets is not None and strategy != 'mpc':
        raise ValueError('a mean-free prediction (sheets) is for the MPC only')
    b = disturbance_rhs(problem, profile, positions)
    w_u = problem.input_scale
    x0 = w_u * np.asarray(positions, dtype=float)
    svd = problem.svd
    if held is not None and np.any(held) and strategy != 'mpc':
        # Zones off control: the SVD controller runs the decouplers of the plant without them.
        held = np.asarray(held, dtype=bool)
        svd = plant_svd(problem.scaled_gain * ~held[None, :])
        b = b - problem.scaled_gain @ np.where(held, x0, 0.0)  # what the held zones do
    controlled = (np.ones(svd.sigma.size, bool) if strategy == 'mpc'
                  else svd.controlled(epsilon))
    if not np.any(controlled):
        raise ValueError(f'epsilon {epsilon:g} leaves no controlled mode')
    hessian, f = _objective(problem, svd, strategy, b, x0, controlled, picketing, sheets)
    scaled = problem.scaled_limits()
    rows, row_low, row_high = scaled.rows()
    # At a fixed point u = u_prev: only the range (and held zones) bound, not the move.
    low = np.where(held, x0, scaled.lower) if held is not None else scaled.lower
    high = np.where(held, x0, scaled.upper) if held is not None else scaled.upper
    solver = make_qp_solver('daqp', hessian, rows, 1e-10)
    x, iterations = solver.solve(f, low, high, row_low, row_high, x0)
    setpoints = problem.limits.clip_range(x / w_u)
    predicted = np.asarray(profile, dtype=float) + problem.gain @ (setpoints - positions)
    return Prediction(strategy, setpoints, predicted, problem.limits.at_range(setpoints),
                      int(np.count_nonzero(controlled)), iterations)


def weighted_two_sigma(model: CdModel, profile: np.ndarray) -> Tuple[np.ndarray, float]:
    """
    Return (each measurement's on-sheet 2-sigma, their combination).

    The combination is sqrt(sum_p (weight_p 2-sigma_p)^2): the figure the stacked problem's
    output scaling trades the properties by (one measurement: weight times its 2-sigma).
    """
    values = np.array([two_sigma(profile[s][m.on_sheet]) for s, m in
                       zip(model.measurement_slices(), model.measurements)])
    weights = np.array([m.weight for m in model.measurements])
    return values, float(np.sqrt(np.sum((weights * values) ** 2)))


def epsilon_candidates(sigma: np.ndarray, stride: int = 1) -> np.ndarray:
    """
    Return one epsilon per number of controlled modes k (every ``stride``-th, and k = r).

    epsilon_k lies halfway between sigma_k and sigma_(k+1) (0 for all r modes), so that exactly
    k modes have sigma_i > epsilon_k.
    """
    sigma = np.asarray(sigma, dtype=float)
    r = sigma.size
    counts = sorted(set(range(stride, r, stride)) | {r})
    return np.array([0.5 * (sigma[k - 1] + sigma[k]) if k < r else 0.0 for k in counts])


def best_epsilon(model: CdModel, problem: StackedProblem, profile: np.ndarray,
                 positions: np.ndarray, strategy: str = 'svd_clipping',
                 strides: Tuple[int, ...] = (12, 4, 1)) -> Tuple[float, Prediction, np.ndarray]:
    """
    Return (epsilon, its prediction, table): the epsilon of the best predicted 2-sigma.

    The number of modes k is searched coarse to fine: every ``strides[0]``-th count, then
    every ``strides[1]``-th within ``strides[0]`` of the best so far, and so on down to 1
    (about 23 QPs for 105 modes instead of 105). The 2-sigma against k is not unimodal
    everywhere, so a narrow dip between two coarse counts can be missed; on the two-beam case
    of the tests it finds the exhaustive search's best (90 modes). ``table`` has rows (k,
    epsilon, combined 2-sigma) of every k evaluated, sorted by k.
    """
    sigma = problem.svd.sigma
    every = epsilon_candidates(sigma, 1)  # index k - 1 holds epsilon_k
    tried = {}
    r = sigma.size
    window = (1, r)
    for stride in strides:
        counts = set(range(window[0], window[1] + 1, max(stride, 1))) | {window[1]}
        for k in sorted(counts - set(tried)):
            result = predict(problem, profile, positions, strategy, epsilon=float(every[k - 1]))
            tried[k] = (float(every[k - 1]), weighted_two_sigma(model, result.profile)[1],
                        result)
        best_k = min(tried, key=lambda k: tried[k][1])
        window = (max(1, best_k - stride + 1), min(r, best_k + stride - 1))
    table = np.array([(k, tried[k][0], tried[k][1]) for k in sorted(tried)])
    return tried[best_k][0], tried[best_k][2], table
