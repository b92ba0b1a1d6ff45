"""
The actuator limits of one or several beams and their projection through the QP layer.

Reference values: the projection computed here by scipy.optimize (SLSQP) on constraint
matrices built in the test from the definitions, a KKT check written here (stationarity with
multipliers of the right sign found by nonnegative least squares), the closed forms of a mean
held at a value and of the picketing penalty's normal equations, and the definitions of the
constraints.
"""

from cd_core.limits import ActuatorLimits, bending, first_difference
from cd_core.qp import make_qp_solver, QpError
import numpy as np
import pytest
from scipy import sparse
from scipy.optimize import minimize, nnls

TIGHT = {'minimum': -1.0, 'maximum': 1.0, 'max_move': 0.3, 'max_bending': 0.05,
         'max_bend1': 0.08, 'average_min': -0.02, 'average_max': 0.03}


def explicit_rows(n, limits):
    """Return (A, low, high) of range, move-free bend and average limits, built from scratch."""
    eye = np.eye(n)
    d1, d2 = eye[1:] - eye[:-1], eye[:-2] - 2 * eye[1:-1] + eye[2:]
    rows = np.vstack([d1, d2, np.full((1, n), 1.0 / n)])
    high = np.r_[np.full(n - 1, limits['max_bend1']), np.full(n - 2, limits['max_bending']),
                 limits['average_max']]
    low = np.r_[-high[:-1], limits['average_min']]
    return rows, low, high


def feasible(x, previous, limits=TIGHT, held=None, atol=1e-8):
    """Return whether x meets every single-beam constraint to atol, held zones exactly."""
    ok = (np.all(x >= limits['minimum'] - atol) and np.all(x <= limits['maximum'] + atol)
          and np.all(np.abs(x - previous) <= limits['max_move'] + atol)
          and np.all(np.abs(first_difference(x)) <= limits['max_bend1'] + atol)
          and np.all(np.abs(bending(x)) <= limits['max_bending'] + atol)
          and limits['average_min'] - atol <= x.mean() <= limits['average_max'] + atol)
    return bool(ok and (held is None or np.array_equal(x[held], previous[held])))


def smooth_previous(rng, n):
    """Return a smooth profile inside every limit of TIGHT."""
    x = 0.02 * np.sin(np.linspace(0, 3 * np.pi, n) + rng.uniform(0, 6))
    assert feasible(x, x)
    return x


def kkt_residual(x, request, metric, rows, low, high):
    """
    Return the stationarity residual of x as a projection (H (x - r) + sum of normals = 0).

    The active rows (bounds included) at x get multipliers >= 0 in their outward direction,
    found by nonnegative least squares; the residual is what no such multipliers explain.
    """
    values = rows @ x
    tol = 1e-7
    normals = [rows[i] for i in np.flatnonzero(values >= high - tol)]
    normals += [-rows[i] for i in np.flatnonzero(values <= low + tol)]
    gradient = metric @ (x - request)
    if not normals:
        return float(np.linalg.norm(gradient))
    _, residual = nnls(np.array(normals).T, -gradient)
    return float(residual)


def box_rows(n, previous, limits):
    """Return the box of range and move as rows (identity) with its bounds."""
    low = np.maximum(limits['minimum'], previous - limits['max_move'])
    high = np.minimum(limits['maximum'], previous + limits['max_move'])
    return np.eye(n), low, high


@pytest.mark.parametrize('seed', range(4))
def test_projection_agrees_with_slsqp_and_meets_kkt(seed):
    """The Euclidean projection equals SLSQP's (1e-12 asked, 2e-7 seen: atol 1e-6) and is KKT."""
    rng = np.random.default_rng(seed)
    n = 30
    limits = ActuatorLimits.single(**TIGHT)
    previous = smooth_previous(rng, n)
    request = previous + rng.normal(0.0, 0.2, n)
    x = limits.report(request, previous).realized
    assert feasible(x, previous)
    rows, low, high = explicit_rows(n, TIGHT)
    eye, box_low, box_high = box_rows(n, previous, TIGHT)
    all_rows = np.vstack([rows, eye])
    lows, highs = np.r_[low, box_low], np.r_[high, box_high]
    found = minimize(lambda z: 0.5 * np.sum((z - request) ** 2), previous,
                     jac=lambda z: z - request, method='SLSQP',
                     constraints=[{'type': 'ineq', 'fun': lambda z: highs - all_rows @ z,
                                   'jac': lambda z: -all_rows},
                                  {'type': 'ineq', 'fun': lambda z: all_rows @ z - lows,
                                   'jac': lambda z: all_rows}],
                     options={'ftol': 1e-12, 'maxiter': 500})
    assert found.success
    np.testing.assert_allclose(x, found.x, atol=1e-6)
    # daqp's own optimality is tighter: the KKT residual at ~1e-10 (5x: 5e-9 allowed).
    assert kkt_residual(x, request, np.eye(n), all_rows, lows, highs) < 5e-9


def test_projection_in_a_metric_meets_kkt():
    """A metric H (symmetric positive definite): x meets KKT in H, and differs from Euclidean."""
    rng = np.random.default_rng(5)
    n = 40
    q = np.linalg.qr(rng.normal(size=(n, n)))[0]
    metric = (q * np.logspace(0, 3, n)) @ q.T
    limits = ActuatorLimits.single(**TIGHT)
    previous = smooth_previous(rng, n)
    request = previous + rng.normal(0.0, 0.2, n)
    x = limits.projection(n, metric).project(request, previous)
    rows, low, high = explicit_rows(n, TIGHT)
    eye, box_low, box_high = box_rows(n, previous, TIGHT)
    assert feasible(x, previous)
    residual = kkt_residual(x, request, metric, np.vstack([rows, eye]), np.r_[low, box_low],
                            np.r_[high, box_high])
    assert residual < 1e-7 * np.linalg.norm(metric @ (x - request))  # ~1e-11 seen
    assert np.max(np.abs(x - limits.report(request, previous).realized)) > 1e-3


def test_sparse_metric_at_1000_zones_goes_to_osqp_and_is_feasible():
    """At n = 1,000 a banded H goes to OSQP on the sparse form: feasible and KKT."""
    rng = np.random.default_rng(3)
    n = 1000
    d = sparse.diags([np.ones(n - 1), -np.ones(n - 1)], [0, 1], (n - 1, n))
    metric = np.eye(n) + 4.0 * (d.T @ d).toarray()
    limits = ActuatorLimits.single(**TIGHT)
    previous = smooth_previous(rng, n)
    request = previous + rng.normal(0.0, 0.5, n)
    projection = limits.projection(n, metric)
    assert projection.solver_name == 'osqp'
    x = projection.project(request, previous)
    assert feasible(x, previous, atol=1e-6)  # OSQP's tolerance, polished to ~1e-10
    rows, low, high = explicit_rows(n, TIGHT)
    eye, box_low, box_high = box_rows(n, previous, TIGHT)
    residual = kkt_residual(x, request, metric, np.vstack([rows, eye]), np.r_[low, box_low],
                            np.r_[high, box_high])
    assert residual < 1e-6 * np.linalg.norm(metric @ (x - request))


def test_multi_beam_limits_are_per_zone_and_per_beam():
    """Two beams: per-zone range, per-beam bends and averages, no coupling across the seam."""
    sizes = (12, 8)
    lower = np.r_[np.full(12, -1.0), np.full(8, 0.0)]
    upper = np.r_[np.full(12, 1.0), np.full(8, 100.0)]
    limits = ActuatorLimits(lower=lower, upper=upper, max_move=np.full(20, 50.0), sizes=sizes,
                            max_bend1=(0.1, np.inf), max_bending=(np.inf, 2.0),
                            average_min=(-np.inf, 40.0), average_max=(np.inf, 40.0))
    limits.validate()
    previous = np.r_[np.zeros(12), np.full(8, 40.0)]
    request = np.r_[np.linspace(-2.0, 2.0, 12), np.linspace(0.0, 120.0, 8)]
    x = limits.report(request, previous).realized
    first, second = x[:12], x[12:]
    assert np.all(second >= -1e-9) and np.all(second <= 100 + 1e-9)
    assert np.max(np.abs(np.diff(first))) <= 0.1 + 1e-9
    assert np.max(np.abs(bending(second))) <= 2.0 + 1e-9
    assert second.mean() == pytest.approx(40.0, abs=1e-8)
    assert abs(second[0] - first[-1]) > 0.5  # the seam is free of beam 1's bend limit 0.1
    # The beams do not interact: each is the projection of its own request alone.
    alone = ActuatorLimits(lower=-1.0, upper=1.0, max_move=50.0, max_bend1=0.1)
    np.testing.assert_allclose(first, alone.report(request[:12], previous[:12]).realized,
                               atol=1e-8)


def test_single_is_the_scalar_form_of_one_beam():
    """ActuatorLimits.single(minimum, maximum, ...) equals the keyword form with scalars."""
    single = ActuatorLimits.single(**TIGHT, picketing_weight=0.5)
    assert (single.minimum, single.maximum, single.max_move) == (-1.0, 1.0, 0.3)
    assert single.max_bending == 0.05 and single.lower == -1.0 and single.sizes is None
    rows, low, high = single.rows(10)
    ref_rows, ref_low, ref_high = explicit_rows(10, TIGHT)
    np.testing.assert_array_equal(rows.toarray(), ref_rows)
    np.testing.assert_array_equal(low, ref_low)
    np.testing.assert_array_equal(high, ref_high)


def test_feasible_request_passes_unchanged_and_admits_is_strict():
    """A request inside every limit comes back exactly; a move at its limit binds."""
    limits = ActuatorLimits.single(**TIGHT)
    previous = np.zeros(200)
    request = 0.01 * np.sin(np.linspace(0, 2 * np.pi, 200))
    assert limits.admits(request, previous)
    report = limits.report(request, previous)
    np.testing.assert_allclose(report.realized, request, atol=1e-12)
    assert not np.any(report.saturated) and not report.at_average
    at_move = request.copy()
    at_move[100] = 0.3
    assert not limits.admits(at_move, previous)
    assert not limits.admits(np.where(np.arange(200) == 5, np.nan, request), previous)


def test_average_held_at_a_value():
    """average_min = average_max holds the mean there: a shift by the mean excess (closed form)."""
    limits = ActuatorLimits.single(max_move=1.0, average_min=0.1, average_max=0.1)
    previous = np.full(130, 0.1)
    report = limits.report(previous + np.linspace(0.0, 0.5, 130), previous)
    assert report.at_average
    np.testing.assert_allclose(report.realized, previous + np.linspace(0, 0.5, 130) - 0.25,
                               atol=1e-9)


def test_first_order_bend_limit_alone():
    """A step of 1 between neighbours with max_bend1 = 0.1: differences <= 0.1, mean kept."""
    request = np.r_[np.zeros(20), np.ones(20)]
    x = ActuatorLimits.single(max_bend1=0.1).apply(request, np.zeros(40))
    assert np.max(np.abs(np.diff(x))) <= 0.1 + 1e-9
    assert x.mean() == pytest.approx(0.5, abs=1e-9)  # the step's symmetry x_j + x_39-j = 1


def test_held_zones_do_not_move():
    """Zones held off control stay exactly where they were; the rest obey every limit."""
    rng = np.random.default_rng(7)
    limits = ActuatorLimits.single(**TIGHT)
    previous = smooth_previous(rng, 130)
    held = np.zeros(130, dtype=bool)
    held[[12, 57, 58]] = True
    x = limits.apply(previous + rng.normal(0, 0.5, 130), previous, held)
    assert feasible(x, previous, held=held)


def test_a_path_of_requests_has_no_jump():
    """The projection is 1-Lipschitz: realized profiles move no more than the requests do."""
    rng = np.random.default_rng(11)
    limits = ActuatorLimits.single(**TIGHT)
    previous = smooth_previous(rng, 130)
    start = previous + rng.normal(0.0, 0.3, 130)
    direction = rng.normal(0.0, 0.002, 130)
    last = None
    for k in range(30):
        x = limits.report(start + k * direction, previous).realized
        assert feasible(x, previous)
        if last is not None:
            assert np.linalg.norm(x - last) <= np.linalg.norm(direction) + 1e-8
        last = x
    assert limits.stats.failed == 0 and limits.stats.projections == 30


def test_an_empty_set_is_an_error_and_the_plant_takes_a_safe_step():
    """
    A previous profile beyond the bend limit with a small move limit: no projection exists.

    report raises QpError (counted); the plant's apply moves as far towards the request as no
    row gets worse than the previous profile had it, inside the box.
    """
    limits = ActuatorLimits.single(max_move=0.001, max_bending=0.05)
    previous = np.zeros(30)
    previous[15] = 1.0  # second differences of -2 and 1: far beyond 0.05
    with pytest.raises(QpError):
        limits.report(previous + 0.5, previous)
    assert limits.stats.failed == 1
    x = limits.apply(previous + 0.5, previous)
    assert limits.stats.failed == 2
    assert np.all(np.isfinite(x)) and np.all(np.abs(x - previous) <= 0.001 + 1e-12)
    assert np.all(np.abs(bending(x)) <= np.maximum(0.05, np.abs(bending(previous))) + 1e-12)


def test_picketing_penalty_solves_its_normal_equations():
    """smooth(r) solves (I + rho D2^T D2) x = r (dense reference) for n = 3 and 50."""
    for n in (3, 50):
        r = np.random.default_rng(n).normal(size=n)
        d2 = np.eye(n)[:-2] - 2 * np.eye(n)[1:-1] + np.eye(n)[2:]
        reference = np.linalg.solve(np.eye(n) + 2.5 * d2.T @ d2, r)
        np.testing.assert_allclose(ActuatorLimits.single(picketing_weight=2.5).smooth(r),
                                   reference, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('bad, reason', [
    ({'max_bend1': 0.0}, 'positive'), ({'average_min': 1.0, 'average_max': 0.0}, 'exceeds'),
    ({'minimum': 0.0, 'maximum': 1.0, 'average_min': 2.0}, 'outside'),
    ({'picketing_weight': -1.0}, 'picketing'), ({'average_max': float('nan')}, 'NaN'),
    ({'minimum': 1.0, 'maximum': 0.0}, 'exceeds')])
def test_bad_limits_are_refused_with_a_reason(bad, reason):
    """An empty or meaningless constraint set raises ValueError naming the problem."""
    with pytest.raises(ValueError, match=reason):
        ActuatorLimits.single(**bad).validate()


def test_bad_beam_limits_are_refused_with_a_reason():
    """Arrays and sizes that disagree, or a bend limit per beam missing, are refused."""
    with pytest.raises(ValueError, match='disagree'):
        ActuatorLimits(lower=np.zeros(5), upper=np.ones(6)).validate()
    with pytest.raises(ValueError, match='beam'):
        ActuatorLimits(lower=np.zeros(5), sizes=(2, 3), max_bending=(1.0,)).validate()


def test_scaled_limits_scale_every_kind():
    """Limits of x = s u, s constant per beam: ranges, moves, bends and averages scale by s."""
    limits = ActuatorLimits(lower=np.zeros(5), upper=np.full(5, 100.0), max_move=np.full(5, 20),
                            sizes=(2, 3), max_bending=(np.inf, 10.0), average_min=(0.0, 30.0),
                            average_max=(100.0, 40.0))
    scaled = limits.scaled(np.r_[0.01, 0.01, 0.1, 0.1, 0.1])
    np.testing.assert_allclose(scaled.upper, [1.0, 1.0, 10.0, 10.0, 10.0])
    assert scaled.max_bending == (np.inf, 1.0) and scaled.average_min == (0.0, 3.0)
    with pytest.raises(ValueError, match='same inside each beam'):
        limits.scaled(np.r_[0.01, 0.02, 0.1, 0.1, 0.1])


class _Inaccurate:
    """An OSQP result that says 'solved inaccurate' (status_val 2)."""

    class info:  # noqa: N801, A003 - OSQP's attribute names
        status_val, status, iter = 2, 'solved inaccurate', 10  # noqa: A003

    x = np.zeros(2)


def test_qp_status_is_checked_for_every_solver(monkeypatch):
    """Infeasible QPs raise QpError on daqp, OSQP and ProxQP; 'solved inaccurate' is one."""
    rows = sparse.csr_matrix(np.array([[1.0, 1.0]]))
    for name in ('daqp', 'osqp', 'proxsuite'):
        solver = make_qp_solver(name, np.eye(2), rows)
        x, _ = solver.solve(np.array([-1.0, -1.0]), -np.ones(2), np.ones(2), np.array([-1.0]),
                            np.array([1.0]))
        np.testing.assert_allclose(x, [0.5, 0.5], atol=1e-5)  # argmin on x1 + x2 <= 1
        with pytest.raises(QpError, match=name):  # x in [0, 1]^2 with x1 + x2 >= 3: empty
            solver.solve(np.zeros(2), np.zeros(2), np.ones(2), np.array([3.0]),
                         np.array([4.0]))
    solver = make_qp_solver('osqp', np.eye(2), rows)
    monkeypatch.setattr(solver._solver, 'solve', lambda **kwargs: _Inaccurate())
    with pytest.raises(QpError, match='solved inaccurate'):
        solver.solve(np.zeros(2), -np.ones(2), np.ones(2), np.array([-1.0]), np.array([1.0]))


def test_daqp_warm_starts_from_its_last_working_set():
    """The same QP again takes no more iterations than the first time (its working set kept)."""
    rng = np.random.default_rng(2)
    n = 60
    limits = ActuatorLimits.single(**TIGHT)
    rows, low, high = limits.rows(n)
    solver = make_qp_solver('daqp', np.eye(n), rows)
    previous = smooth_previous(rng, n)
    request = previous + rng.normal(0.0, 0.3, n)
    box = limits.box(previous)
    first, cold = solver.solve(-request, *box, low, high)
    again, warm = solver.solve(-request, *box, low, high)
    np.testing.assert_allclose(again, first, atol=1e-12)
    assert cold > 5 and warm < cold
