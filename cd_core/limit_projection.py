"""
The projection of a request onto the actuator limits, in a metric H: one QP of the QP layer.

    x = argmin_{x in C} (x - w)^T H (x - w),   C the limits of :mod:`cd_core.limits`,

with H the identity for the Euclidean projection ('clipping': a clip when C is a box) or the
controller's metric ('mode_space', :mod:`cd_control.svd.mode_metric`). H and the rows of C are
fixed, so the solver is set up once and warm-started every sample (:mod:`cd_core.qp`).

Which solver (``solver='auto'``), as measured on the bench_mpc limits (range +-0.5, move 0.05,
bending 0.1) with 0.3-lbs random profiles: at 650 x 130 the mode-space H is dense (12 modes
uncontrolled) and daqp's warm-started workspace takes 0.4-0.6 ms a projection; at 10,000 x
1,000 with every mode controlled and IMC gains k_i ~ 1 / s_i, H is proportional to
G^T G, banded (15 nonzeros a row), and OSQP on that sparse H takes 4-6 ms against daqp's 41-57
ms. So: OSQP where H (its entries below 1e-13 of the largest dropped, which must change H by
at most 1e-12 relative) has at most 5 % nonzeros and n >= 500; daqp otherwise.
"""

from typing import Any, Optional, TYPE_CHECKING, Union

from cd_core.qp import make_qp_solver, QP_SOLVERS, QpError
import numpy as np
from scipy import sparse

if TYPE_CHECKING:  # the limits make their projections; this module needs only their methods
    from cd_core.limits import ActuatorLimits

__all__ = ['LimitProjection', 'OSQP_EPS', 'SPARSE_MIN_ZONES']

#: From this many zones a sparse H goes to OSQP (below, daqp's dense workspace is faster).
SPARSE_MIN_ZONES = 500
#: OSQP's absolute and relative tolerance for a projection.
OSQP_EPS = 1e-9


def _sparse_form(metric: np.ndarray) -> Optional[sparse.csc_matrix]:
    """Return H without its negligible entries if that is sparse and H to 1e-12, else None."""
    threshold = 1e-13 * float(np.max(np.abs(metric)))
    kept = np.abs(metric) > threshold
    if np.count_nonzero(kept) > 0.05 * metric.size:
        return None
    dropped = float(np.linalg.norm(np.where(kept, 0.0, metric)))
    if dropped > 1e-12 * float(np.linalg.norm(metric)):
        return None
    return sparse.csc_matrix(np.where(kept, metric, 0.0))


class LimitProjection:
    """
    The projection onto one set of limits for n zones in a fixed metric.

    Parameters
    ----------
    limits : ActuatorLimits
        The constraint set.
    n : int
        The number of zones.
    metric : numpy.ndarray, optional
        H (n x n), symmetric positive definite; None: the Euclidean projection.
    solver : str
        'auto' (see the module docstring) or one of :data:`cd_core.qp.QP_SOLVERS`.

    Attributes
    ----------
    solver_name : str
        The QP solver in use ('none' for a box without metric: a clip).

    """

    def __init__(self, limits: 'ActuatorLimits', n: int, metric: Optional[np.ndarray] = None,
                 solver: str = 'auto') -> None:
        limits.validate(n)
        if solver != 'auto' and solver not in QP_SOLVERS:
            raise ValueError(f"unknown QP solver {solver!r}; 'auto' or one of "
                             f"{', '.join(QP_SOLVERS)}")
        self.limits, self.n = limits, int(n)
        rows, self._row_low, self._row_high = limits.rows(n)
        self.metric = None if metric is None else np.asarray(metric, dtype=float)
        if self.metric is not None and self.metric.shape != (n, n):
            raise ValueError(f'the metric is {self.metric.shape}, the limits have {n} zones')
        self._hessian: Optional[Union[np.ndarray, sparse.spmatrix]] = None
        self._solver: Any = None
        self.solver_name = 'none'
        if self.metric is None and rows.shape[0] == 0:
            return  # a box: the projection is a clip
        hessian: Union[np.ndarray, sparse.spmatrix] = (
            sparse.identity(n, format='csc') if self.metric is None else self.metric)
        if solver == 'auto':
            solver = 'daqp'
            if n >= SPARSE_MIN_ZONES:
                found = hessian if self.metric is None else _sparse_form(self.metric)
                if found is not None:
                    hessian, solver = found, 'osqp'
        self._hessian = None if self.metric is None else hessian
        # OSQP to 1e-9: at 1e-6 its polish failed on a banded metric (n = 1,000) and left
        # errors of 2e-5; at 1e-9 within 3e-8 of daqp's projection, at a similar time.
        settings = {'eps_abs': OSQP_EPS, 'eps_rel': OSQP_EPS} if solver == 'osqp' else {}
        self._solver = make_qp_solver(solver, hessian, rows, 1e-10, **settings)
        self.solver_name = solver

    def project(self, requested: np.ndarray, previous: np.ndarray,
                held: Optional[np.ndarray] = None) -> np.ndarray:
        """
        Return the projection of ``requested`` (smoothed first, with a picketing penalty).

        Raises
        ------
        cd_core.qp.QpError
            When the QP is not solved (counted in the limits' ``stats.failed``).

        """
        limits = self.limits
        wanted = limits.smooth(requested)
        low, high = limits.box(previous, held)
        clipped = np.asarray(np.clip(wanted, low, high))
        # The clip is the projection if it meets the rows and the metric is Euclidean, or if
        # it changed nothing: no QP then (exact, and the request comes back as it is).
        if self._solver is None or ((self.metric is None or np.array_equal(clipped, wanted))
                                    and self._meets_rows(clipped)):
            return clipped
        q = -(wanted if self._hessian is None else self._hessian @ wanted)
        limits.stats.projections += 1
        try:
            x, _ = self._solver.solve(q, low, high, self._row_low, self._row_high, previous)
        except QpError:
            limits.stats.failed += 1
            raise
        if not np.all(np.isfinite(x)):
            limits.stats.failed += 1
            raise QpError(f'{self.solver_name} returned a non-finite solution')
        return np.asarray(np.clip(x, low, high))  # the solver's tolerance off the box

    def _meets_rows(self, x: np.ndarray) -> bool:
        values = self.limits.rows(self.n)[0] @ x
        return bool(np.all(values >= self._row_low) and np.all(values <= self._row_high))
