"""
The demo scenarios of issue 13 from the demo executable's entry point, read back from the bag.

Each run must give finite setpoints, inside the limits it was given, without a jump beyond the
move limit (at a switch included). References: the limits as configured; the best achievable
2-sigma of the streak under the 118 controlled modes, derived from the streak formula and
numpy's SVD of P_CD (reference_values.streak_best_two_sigma: 0.01045 lbs); for the off-control
runs, the least-squares residual over the singular directions of P_CD without the off columns
above epsilon (np.linalg.svd here). A loop that reaches its best gets within 1 % of it.
"""

import io
import json
from pathlib import Path

from cd_control.bags.analysis import read_bag
from cd_control.launch import demo
from cd_control.launch.scenarios import list_scenarios, load_scenario
from cd_core.limits import bending
from cd_core.metrics import two_sigma
from cd_core.model import load_model
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest
from reference_values import streak_best_two_sigma  # noqa: I100 - test folder helper
from reference_values import streak_open_loop_two_sigma, streak_profile_from_formula
from scipy.optimize import minimize

pytestmark = pytest.mark.ros
NEW = ('scanner_md', 'zone_sticks', 'zone_off_control', 'tight_constraints',
       'tight_constraints_mpc')


def run(name: str, tmp_path: Path):
    """Run a scenario in-process; return its metrics and setpoints (samples x n)."""
    demo.run_demo(load_scenario(name), tmp_path / name, plots=False, stream=io.StringIO(),
                  ros_args=['--log-level', 'warn'])
    metrics = json.loads((tmp_path / name / 'report' / 'metrics.json').read_text())
    setpoints = np.asarray(read_bag(tmp_path / name / 'bag').values('actuator_setpoints'))
    assert setpoints.shape[1] == 130 and np.all(np.isfinite(setpoints))
    return metrics, setpoints


def best_without(zones):
    """Return the 2-sigma the controlled directions of P_CD[:, on] leave of the streak."""
    gain = load_model('paper_machine').interaction_matrix()
    on = np.ones(130, dtype=bool)
    on[list(zones)] = False
    u, s, _ = np.linalg.svd(gain[:, on], full_matrices=False)
    u_c = u[:, s > 0.12]
    d = PlantSimulator(load_model('paper_machine'), SimulatorConfig()).disturbance_profile
    return two_sigma(d - u_c @ (u_c.T @ d)), gain


def test_new_scenarios_are_listed():
    """The five scenarios of issue 13 are among those that ``demo --list`` shows."""
    assert set(NEW) <= set(list_scenarios())


def test_scanner_scenario_price(tmp_path):
    """On the scanner estimate the loop reaches the full-profile best (within 1 %)."""
    metrics, u = run('scanner_md', tmp_path)
    # The recorded profile is the estimate (MD residue in it); judge the true profile at
    # steady state, P_CD u + d, over the setpoints of the last 10 minutes.
    _, gain = best_without([])
    d = PlantSimulator(load_model('paper_machine'), SimulatorConfig()).disturbance_profile
    true = np.mean([two_sigma(gain @ x + d) for x in u[-30:]])
    assert true <= 1.01 * streak_best_two_sigma()
    assert metrics['final_2sigma'] < 0.1 * streak_open_loop_two_sigma()


def test_zone_sticks_scenario(tmp_path):
    """Zone 60 is taken off control; no jump beyond 0.05; held after; best without it (1 %)."""
    metrics, u = run('zone_sticks', tmp_path)
    assert np.max(np.abs(np.diff(u, axis=0))) <= 0.05 + 1e-12
    assert np.ptp(u[-60:, 60]) == 0.0
    best, _ = best_without([60])
    # At most the best of the other zones (the stuck zone's frozen move helps a little: 0.94 x).
    assert metrics['final_2sigma'] <= 1.01 * best


def test_zone_off_control_scenario(tmp_path):
    """[12, 57] off at 15 min through the parameter service: held, bumpless, near best."""
    metrics, u = run('zone_off_control', tmp_path)
    (action,) = metrics['scenario']['actions']
    assert action['successful'] and action['set'] == {'actuators_off_control': [12, 57]}
    assert np.max(np.abs(np.diff(u, axis=0))) <= 0.05 + 1e-12
    assert np.ptp(u[-120:, [12, 57]], axis=0).max() == 0.0
    best, _ = best_without([12, 57])
    assert metrics['final_2sigma'] <= 1.01 * best


def mpc_optimum(limit=0.5, max_bending=0.1):
    """Return predict's 2-sigma of the MPC's steady state under the tight limits (one QP)."""
    from cd_control.predict.steady_state import predict
    from cd_core.limits import ActuatorLimits
    from cd_core.model import load_model
    from cd_design.stacked import stacked_problem
    problem = stacked_problem(load_model('paper_machine'))
    n = problem.gain.shape[1]
    limits = ActuatorLimits(lower=np.full(n, -limit), upper=np.full(n, limit),
                            max_move=np.full(n, 0.05), sizes=(n,), max_bend1=(np.inf,),
                            max_bending=(max_bending,))
    problem = type(problem)(problem.gain, problem.output_scale, problem.input_scale,
                            problem.svd, limits, problem.target)
    return two_sigma(predict(problem, streak_profile_from_formula(), np.zeros(n), 'mpc').profile)


def constrained_best(limit=0.5, max_bending=0.1):
    """
    Return the least 2-sigma of P_CD u + d with |u| <= limit and every |bending| <= max_bending.

    Bending is u[j-1] - 2 u[j] + u[j+1]. The steady state no controller within those limits can
    beat (the move limit does not bind at steady state): a quadratic program solved by scipy's
    SLSQP, d the streak formula.
    """
    gain = load_model('paper_machine').interaction_matrix()
    n = gain.shape[1]
    second = np.zeros((n - 2, n))
    for j in range(n - 2):
        second[j, j:j + 3] = (1.0, -2.0, 1.0)
    centred = np.eye(gain.shape[0]) - 1.0 / gain.shape[0]  # 2-sigma leaves out the mean
    a, b = centred @ gain, centred @ streak_profile_from_formula()
    hess, grad = a.T @ a, a.T @ b
    result = minimize(lambda u: 0.5 * u @ hess @ u + grad @ u, np.zeros(n),
                      jac=lambda u: hess @ u + grad, method='SLSQP', bounds=[(-limit, limit)] * n,
                      constraints=[{'type': 'ineq', 'fun': lambda u: max_bending - second @ u,
                                    'jac': lambda u: -second},
                                   {'type': 'ineq', 'fun': lambda u: max_bending + second @ u,
                                    'jac': lambda u: second}],
                      options={'ftol': 1e-15, 'maxiter': 1000})
    assert result.success, result.message
    return two_sigma(gain @ result.x + streak_profile_from_formula())


def test_tight_constraints_svd_against_mpc(tmp_path):
    """
    The MPC ends at its steady-state optimum, the SVD controller within 2 % of the MPC.

    Both inside range 0.5, move 0.05, bending 0.1.

    References: the MPC's constrained steady state as ``predict`` computes it (one daqp QP of
    the MPC's cost, mean included: 0.1057 lbs), reached to 1e-9 in the simulator core
    (bench_mpc), asserted to 1e-6; and the constrained optimum of the 2-sigma itself
    (:func:`constrained_best`, the mean left out, scipy's SLSQP: 0.0575 lbs), which the MPC's
    cost does not aim at unless ``mean_free`` (then it ends there: test_mpc.py). The SVD
    controller projects in the scaled mode metric (constraint_handling mode_space, the
    default), where the constrained CD-MPC settles too: both end at 0.1057 lbs (clipping ends
    at 0.1207).
    """
    finals = {}
    for name in ('tight_constraints', 'tight_constraints_mpc'):
        metrics, u = run(name, tmp_path)
        tol = 1e-9 * (1 + 0.5)
        assert np.max(np.abs(u)) <= 0.5 + tol
        assert np.max(np.abs(np.diff(u, axis=0))) <= 0.05 + tol
        assert max(np.max(np.abs(bending(x))) for x in u) <= 0.1 + tol
        finals[name] = metrics['final_2sigma']
    best = constrained_best()
    assert best < finals['tight_constraints_mpc']
    assert finals['tight_constraints_mpc'] == pytest.approx(mpc_optimum(), rel=1e-6)
    assert best < finals['tight_constraints'] <= 1.02 * finals['tight_constraints_mpc']
