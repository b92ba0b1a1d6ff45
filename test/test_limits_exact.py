"""
The exact projection of the actuator limits (issue 10): exact, warm-started, flagged, no jumps.

Reference values: the projection QP solved by daqp on dense matrices built here from the
definitions (held zones as equality bounds), and by scipy.optimize's SLSQP (a solver that shares
no code with the limits); the non-expansiveness of a Euclidean projection onto a convex set
(||P(a) - P(b)|| <= ||a - b||), which a jump between methods would break.
"""

from cd_core.limits import ActuatorLimits, bending, first_difference
from cd_core.polytope import Polytope
from cd_core.projection import project
import daqp
import numpy as np
import pytest
from scipy.optimize import minimize

TIGHT = {'minimum': -1.0, 'maximum': 1.0, 'max_move': 0.3, 'max_bending': 0.05,
         'max_bend1': 0.08, 'average_min': -0.02, 'average_max': 0.03}
ATOL = 3e-9  # the limits' 1e-9 relative tolerance at |x| <= 1, plus rounding


def constraint_rows(limits, previous, held):
    """Return (rows, upper, lower) of every constraint, box first, as dense matrices."""
    n = previous.size
    eye = np.eye(n)
    lo = np.maximum(limits.minimum, previous - limits.max_move)
    hi = np.minimum(limits.maximum, previous + limits.max_move)
    lo, hi = np.where(held, previous, lo), np.where(held, previous, hi)
    rows = np.vstack([eye[1:] - eye[:-1], eye[:-2] - 2 * eye[1:-1] + eye[2:],
                      np.full((1, n), 1.0 / n)])
    upper = np.concatenate([hi, np.full(n - 1, limits.max_bend1),
                            np.full(n - 2, limits.max_bending), [limits.average_max]])
    lower = np.concatenate([lo, np.full(n - 1, -limits.max_bend1),
                            np.full(n - 2, -limits.max_bending), [limits.average_min]])
    return rows, upper, lower


def daqp_projection(limits, request, previous, held):
    """Return argmin ||x - request|| over the constraint set, by daqp."""
    rows, upper, lower = constraint_rows(limits, previous, held)
    sense = np.where(upper == lower, 5, 0).astype(np.int32)
    x, _, flag, _ = daqp.solve(np.eye(request.size), -request, rows, upper, lower, sense,
                               primal_tol=1e-13)
    assert flag == 1
    return np.asarray(x)


def feasible(limits, x, previous, held):
    """Return whether x meets every constraint to ATOL and held zones exactly."""
    return bool(np.all(x >= limits.minimum - ATOL) and np.all(x <= limits.maximum + ATOL)
                and np.all(np.abs(x - previous) <= limits.max_move + ATOL)
                and np.all(np.abs(first_difference(x)) <= limits.max_bend1 + ATOL)
                and np.all(np.abs(bending(x)) <= limits.max_bending + ATOL)
                and limits.average_min - ATOL <= x.mean() <= limits.average_max + ATOL
                and np.array_equal(x[held], previous[held]))


def case(seed, n, spread):
    """Return (previous inside every limit, request, held mask) of a random case."""
    rng = np.random.default_rng(seed)
    previous = 0.02 * np.sin(np.linspace(0, 3 * np.pi, n) + rng.uniform(0, 6))
    held = np.zeros(n, dtype=bool)
    if seed % 2:
        held[rng.choice(n, size=max(1, n // 20), replace=False)] = True
    return previous, previous + rng.normal(0.0, spread, n), held


@pytest.mark.parametrize('seed, n, spread', [(0, 10, 0.05), (1, 40, 0.2), (2, 40, 1.0),
                                             (3, 130, 0.05), (4, 130, 0.5), (5, 130, 2.0)])
def test_the_active_set_gives_daqps_projection(seed, n, spread):
    """With steps enough, the active set alone reaches daqp's projection to 3e-9, held or not."""
    limits = ActuatorLimits(**TIGHT, iterations=100000)
    previous, request, held = case(seed, n, spread)
    report = limits.report(request, previous, held)
    assert report.exact and report.method == 'active_set'
    assert feasible(limits, report.realized, previous, held)
    np.testing.assert_allclose(report.realized, daqp_projection(limits, request, previous, held),
                               rtol=0, atol=ATOL)


@pytest.mark.parametrize('seed', range(3))
def test_projection_agrees_with_slsqp(seed):
    """scipy.optimize (SLSQP, 1e-12) finds the same point, to its own accuracy (1e-7)."""
    limits = ActuatorLimits(**TIGHT)
    previous, request, held = case(seed, 12, 0.3)
    general, upper, lower = constraint_rows(limits, previous, held)
    box = list(zip(lower[:12], upper[:12]))
    result = minimize(lambda x: 0.5 * np.sum((x - request) ** 2), previous,
                      jac=lambda x: x - request, method='SLSQP', bounds=box,
                      constraints=[{'type': 'ineq', 'fun': lambda x: upper[12:] - general @ x,
                                    'jac': lambda x: -general},
                                   {'type': 'ineq', 'fun': lambda x: general @ x - lower[12:],
                                    'jac': lambda x: general}],
                      options={'ftol': 1e-14, 'maxiter': 1000})
    assert result.success
    np.testing.assert_allclose(limits.apply(request, previous, held), result.x, atol=1e-7)


def test_a_path_of_requests_has_no_jump():
    """Along a path of requests the realized profiles move no more than the requests do."""
    limits = ActuatorLimits(**TIGHT, iterations=4)  # few steps: daqp takes some samples
    previous, start, held = case(11, 130, 0.3)
    direction = np.random.default_rng(12).normal(0.0, 0.002, 130)
    last, methods = None, set()
    for k in range(40):
        report = limits.report(start + k * direction, previous, held)
        methods.add(report.method)
        assert report.exact and feasible(limits, report.realized, previous, held)
        if last is not None:
            assert np.linalg.norm(report.realized - last) <= np.linalg.norm(direction) + 1e-8
        last = report.realized
    assert {'active_set', 'daqp'} <= methods
    assert limits.stats.by_daqp >= 1 and limits.stats.failed == 0


def test_warm_start_takes_one_solve_for_a_slowly_moving_request():
    """A request that moves a little keeps its active set: one step from the warm start."""
    previous, request, held = case(20, 130, 0.3)
    limits = ActuatorLimits(**TIGHT)
    lower, upper = limits.box(previous, held)
    poly = Polytope(lower, upper, TIGHT['max_bend1'], TIGHT['max_bending'],
                    TIGHT['average_min'], TIGHT['average_max'])
    first = project(request, poly, None, 100000)
    again = project(request + 1e-7 * np.sin(np.arange(130)), poly, first.active)
    assert first.exact and again.exact and again.steps == 1
    np.testing.assert_allclose(again.x, daqp_projection(limits, request + 1e-7 * np.sin(
        np.arange(130)), previous, held), atol=ATOL)


def test_an_empty_set_is_flagged_and_the_profile_stays_safe():
    """
    A previous profile beyond the bend limit with a small move limit: no projection exists.

    The report says so (exact False, method 'failed', counted); the profile is finite, in the
    box, and no second difference is worse than the previous profile's.
    """
    limits = ActuatorLimits(max_move=0.001, max_bending=0.05)
    previous = np.zeros(30)
    previous[15] = 1.0  # second differences of -2 and 1: far beyond 0.05
    report = limits.report(previous + 0.5, previous)
    assert not report.exact and report.method == 'failed'
    assert limits.stats.failed == 1
    x = report.realized
    assert np.all(np.isfinite(x)) and np.all(np.abs(x - previous) <= 0.001 + 1e-12)
    assert np.all(np.abs(bending(x)) <= np.maximum(0.05, np.abs(bending(previous))) + 1e-12)


def test_daqp_leaves_the_cached_constraint_matrices_alone():
    """The cached dense rows that daqp reads through writable buffers stay as built."""
    from cd_core.stencil_rows import dense_constraints
    limits = ActuatorLimits(**TIGHT)  # n < 200: a cold projection goes to daqp
    for seed in range(3):
        previous, request, held = case(seed, 40, 0.5)
        assert limits.report(request, previous, held).method in ('daqp', 'active_set')
    assert limits.stats.by_daqp >= 1
    key = (40, TIGHT['max_bend1'], TIGHT['max_bending'], TIGHT['average_min'],
           TIGHT['average_max'])
    for cached, fresh in zip(dense_constraints(*key), dense_constraints.__wrapped__(*key)):
        np.testing.assert_array_equal(cached, fresh)


@pytest.mark.parametrize('seed, n, spread', [(1000, 40, 0.3), (1001, 130, 0.05),
                                             (1002, 260, 0.3)])
def test_a_random_walk_of_requests_stays_exact(seed, n, spread):
    """Warm-started along a random walk (every path taken), each sample is daqp's projection."""
    limits = ActuatorLimits(**TIGHT)
    previous, request, held = case(seed, n, spread)
    rng = np.random.default_rng(seed)
    methods = set()
    for _ in range(20):
        request = request + rng.normal(0.0, 1e-4, n)
        report = limits.report(request, previous, held)
        methods.add(report.method)
        assert report.exact and feasible(limits, report.realized, previous, held)
        np.testing.assert_allclose(report.realized,
                                   daqp_projection(limits, request, previous, held),
                                   rtol=0, atol=ATOL)
    assert 'active_set' in methods  # the warm start's cached solve was taken, and checked
