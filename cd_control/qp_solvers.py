"""
QP back-ends of the CD-MPC: one interface over daqp, OSQP and ProxQP (PyPI packages).

Each solves min 0.5 x^T H x + f^T x subject to lb <= x <= ub and bl <= A x <= bu with H fixed
between samples (set once) and f, bounds changing every sample. A solver that does not
report success raises :class:`QpError`: the caller then holds, nothing falls back silently.
"""

from typing import Tuple

import numpy as np
from scipy import sparse

__all__ = ['make_qp_solver', 'QP_SOLVERS', 'QpError']

QP_SOLVERS = ('daqp', 'osqp', 'proxsuite')
_BIG = 1e9  # what 'no bound' is passed as to solvers that want finite numbers


class QpError(RuntimeError):
    """A QP the back-end did not solve, with its status."""


def _dense(matrix) -> np.ndarray:
    return matrix.toarray() if sparse.issparse(matrix) else np.asarray(matrix)


def _finite(bound: np.ndarray) -> np.ndarray:
    return np.clip(bound, -_BIG, _BIG)


class _Daqp:
    """Dual active-set solver (dense); warm-started from the previous active set."""

    def __init__(self, hessian: np.ndarray, rows: sparse.csr_matrix, tolerance: float) -> None:
        import daqp
        self._daqp = daqp
        self._h = np.ascontiguousarray(_dense(hessian), dtype=float)
        self._a = np.ascontiguousarray(rows.toarray(), dtype=float)
        self._tol = tolerance

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray, bl: np.ndarray,
              bu: np.ndarray, start: np.ndarray) -> Tuple[np.ndarray, int]:
        upper = np.concatenate([_finite(ub), _finite(bu)])
        lower = np.concatenate([_finite(lb), _finite(bl)])
        sense = np.zeros(upper.size, dtype=np.int32)
        x, _, flag, info = self._daqp.solve(self._h, np.ascontiguousarray(f), self._a, upper,
                                            lower, sense, primal_tol=self._tol)
        if flag != 1:
            raise QpError(f'daqp exit flag {flag}')
        return np.asarray(x, dtype=float), int(info['iterations'])


class _Osqp:
    """
    Operator splitting (sparse ADMM); factorization once, warm-started every sample.

    ADMM at 1e-8 ran into its iteration limit on the paper machine: it stops at 1e-6 and
    polishes (an active-set solve on the detected constraints).
    """

    def __init__(self, hessian: np.ndarray, rows: sparse.csr_matrix, tolerance: float) -> None:
        import osqp
        n = hessian.shape[0]
        self._n = n
        a = sparse.vstack([sparse.identity(n, format='csc'), rows]).tocsc()
        self._solver = osqp.OSQP()
        self._solver.setup(P=sparse.triu(sparse.csc_matrix(hessian)).tocsc(), q=np.zeros(n),
                           A=a, l=np.full(a.shape[0], -np.inf), u=np.full(a.shape[0], np.inf),
                           eps_abs=max(tolerance, 1e-6), eps_rel=max(tolerance, 1e-6),
                           polishing=True, verbose=False,
                           max_iter=20000)

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray, bl: np.ndarray,
              bu: np.ndarray, start: np.ndarray) -> Tuple[np.ndarray, int]:
        self._solver.update(q=f, l=np.concatenate([lb, bl]), u=np.concatenate([ub, bu]))
        result = self._solver.solve(raise_error=False)
        if result.info.status_val not in (1, 2):  # solved, solved inaccurate
            raise QpError(f'osqp status {result.info.status}')
        return np.asarray(result.x, dtype=float), int(result.info.iter)


class _ProxQp:
    """
    Proximal augmented Lagrangian (dense ProxQP), started from the equality-constrained guess.

    Its warm start from the previous result reported feasible MPC problems primal infeasible
    at tolerances below 1e-4 (paper machine, tight bending), so it is not used.
    """

    def __init__(self, hessian: np.ndarray, rows: sparse.csr_matrix, tolerance: float) -> None:
        from proxsuite import proxqp
        n, n_in = hessian.shape[0], rows.shape[0]
        self._qp = proxqp.dense.QP(n, 0, n_in, True)
        self._qp.settings.eps_abs = tolerance
        self._qp.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        self._h = np.asarray(_dense(hessian), dtype=float)
        self._a = np.asarray(rows.toarray(), dtype=float)
        self._ready = False
        self._solved = proxqp.QPSolverOutput.PROXQP_SOLVED

    def solve(self, f: np.ndarray, lb: np.ndarray, ub: np.ndarray, bl: np.ndarray,
              bu: np.ndarray, start: np.ndarray) -> Tuple[np.ndarray, int]:
        args = (None, None, self._a, _finite(bl), _finite(bu), _finite(lb), _finite(ub))
        if self._ready:
            self._qp.update(None, f, *args)
        else:
            self._qp.init(self._h, f, *args)
            self._ready = True
        self._qp.solve()
        if self._qp.results.info.status != self._solved:
            raise QpError(f'proxsuite status {self._qp.results.info.status}')
        return np.array(self._qp.results.x, dtype=float), int(self._qp.results.info.iter)


def make_qp_solver(name: str, hessian: np.ndarray, rows: sparse.csr_matrix,
                   tolerance: float = 1e-8):
    """Return a back-end by name (one of :data:`QP_SOLVERS`) set up for a fixed H and A."""
    classes = {'daqp': _Daqp, 'osqp': _Osqp, 'proxsuite': _ProxQp}
    if name not in classes:
        raise ValueError(f'unknown QP solver {name!r}; one of {", ".join(QP_SOLVERS)}')
    return classes[name](hessian, rows, tolerance)
