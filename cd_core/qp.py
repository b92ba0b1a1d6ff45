"""
The QP layer: one interface over daqp, OSQP and ProxQP (maintained PyPI solvers).

Each back-end solves min 0.5 x^T H x + q^T x subject to low <= x <= high and
row_low <= A x <= row_high with H and A fixed between samples (set once) and q and the bounds
changing every sample. Every status is checked: a QP that is not solved raises
:class:`QpError` naming the solver and its status, and the caller holds; nothing falls back
silently. OSQP's 'solved inaccurate' is such an error (its result meets the tolerances only
loosely), as are daqp's exit flags other than 1 (optimal) and ProxQP's other than solved.

Warm starts: daqp keeps its workspace (H factorized once, :class:`daqp.Model`) and starts each
solve from the last working set; OSQP keeps its factorization and starts from its last primal
and dual iterates; ProxQP starts from the equality-constrained guess (its warm start from the
previous result reported feasible MPC problems primal infeasible below 1e-4).

The solvers are imported at their first set-up (a node that never meets a binding limit does
not pay for the import); :func:`require_qp_solvers` is the start-time check a node calls so that
a missing one stops it at start with one line rather than at the first binding limit.
"""

import importlib.util
from typing import Any, Dict, Optional, Tuple, Type, TYPE_CHECKING, Union

import numpy as np

if TYPE_CHECKING:  # scipy loads with the first sparse matrix, not with the start-time check
    from scipy import sparse

__all__ = ['make_qp_solver', 'PROJECTION_SOLVERS', 'QP_SOLVERS', 'QpError', 'QpSolverMissing',
           'require_qp_solvers']

QP_SOLVERS = ('daqp', 'osqp', 'proxsuite')
#: The back-ends a limits projection (``cd_core.limit_projection``, solver 'auto') picks from.
PROJECTION_SOLVERS = ('daqp', 'osqp')
_BIG = 1e9  # what 'no bound' is passed as to solvers that want finite numbers

Matrix = Union[np.ndarray, 'sparse.spmatrix']


class QpError(RuntimeError):
    """A QP the back-end did not solve, with its status."""


class QpSolverMissing(ImportError):
    """A QP solver a node may need is not installed (one line: which, and the pip command)."""


def require_qp_solvers(names: Tuple[str, ...]) -> None:
    """
    Raise :class:`QpSolverMissing` unless every solver of ``names`` can be imported.

    Finds the packages without importing them (``importlib.util.find_spec``: no import cost at
    start); the pip distribution of each back-end has the back-end's name.

    Raises
    ------
    QpSolverMissing
        Naming the missing solvers and the pip command that installs them.
    ValueError
        For a name that is no back-end of :data:`QP_SOLVERS`.

    """
    unknown = [name for name in names if name not in QP_SOLVERS]
    if unknown:
        raise ValueError(f'unknown QP solver {unknown[0]!r}; one of {", ".join(QP_SOLVERS)}')
    missing = [name for name in names if importlib.util.find_spec(name) is None]
    if missing:
        raise QpSolverMissing(f'QP solver {", ".join(missing)} not installed (pip install '
                              f'{" ".join(missing)}; docs/deployment.md)')


def _dense(matrix: Matrix) -> np.ndarray:
    from scipy import sparse
    if sparse.issparse(matrix):
        return np.asarray(matrix.toarray(), dtype=float)  # type: ignore[union-attr]
    return np.asarray(matrix, dtype=float)


def _finite(bound: np.ndarray) -> np.ndarray:
    return np.asarray(np.clip(bound, -_BIG, _BIG))


class _Daqp:
    """Dual active set (dense): one workspace, each solve warm-started from the last one."""

    def __init__(self, hessian: Matrix, rows: Matrix, tolerance: float) -> None:
        import daqp
        self._model = daqp.Model()
        self._h = np.ascontiguousarray(_dense(hessian))
        self._a = np.ascontiguousarray(_dense(rows))
        self._tol = tolerance
        self._ready = False

    def solve(self, q: np.ndarray, low: np.ndarray, high: np.ndarray, row_low: np.ndarray,
              row_high: np.ndarray, warm: Optional[np.ndarray] = None) -> Tuple[np.ndarray, int]:
        upper = np.concatenate([_finite(high), _finite(row_high)])
        lower = np.concatenate([_finite(low), _finite(row_low)])
        q = np.ascontiguousarray(q, dtype=float)
        if self._ready:
            flag = self._model.update(f=q, bupper=upper, blower=lower)
        else:
            flag, _ = self._model.setup(self._h, q, self._a, upper, lower,
                                        np.zeros(upper.size, dtype=np.int32))
            self._model.settings = {'primal_tol': self._tol}
        if flag < 0:
            self._ready = False  # set up again next time
            raise QpError(f'daqp set-up exit flag {flag}')
        self._ready = True
        x, _, flag, info = self._model.solve()
        if flag != 1:
            self._ready = False  # a failed workspace starts afresh
            raise QpError(f'daqp exit flag {flag} (1 is optimal)')
        return np.asarray(x, dtype=float), int(info['iterations'])


class _Osqp:
    """
    Operator splitting (sparse ADMM); factorization once, warm-started from the last iterates.

    ADMM at 1e-8 ran into its iteration limit on the paper machine: it stops at 1e-6 and
    polishes (an active-set solve on the detected constraints).
    """

    def __init__(self, hessian: Matrix, rows: Matrix, tolerance: float,
                 **settings: Any) -> None:
        import osqp
        from scipy import sparse
        n = hessian.shape[0]
        a = sparse.vstack([sparse.identity(n, format='csc'), sparse.csc_matrix(rows)]).tocsc()
        self._solver = osqp.OSQP()
        self._solver.setup(P=sparse.triu(sparse.csc_matrix(hessian)).tocsc(), q=np.zeros(n),
                           A=a, l=np.full(a.shape[0], -np.inf), u=np.full(a.shape[0], np.inf),
                           eps_abs=max(tolerance, 1e-6), eps_rel=max(tolerance, 1e-6),
                           polishing=True, verbose=False, max_iter=20000)
        if settings:
            self._solver.update_settings(**settings)

    def solve(self, q: np.ndarray, low: np.ndarray, high: np.ndarray, row_low: np.ndarray,
              row_high: np.ndarray, warm: Optional[np.ndarray] = None) -> Tuple[np.ndarray, int]:
        self._solver.update(q=q, l=np.concatenate([low, row_low]),
                            u=np.concatenate([high, row_high]))
        result = self._solver.solve(raise_error=False)
        if result.info.status_val != 1:  # 1 solved; 2 'solved inaccurate' is an error too
            raise QpError(f'osqp status {result.info.status!r}')
        return np.asarray(result.x, dtype=float), int(result.info.iter)


class _ProxQp:
    """Proximal augmented Lagrangian (dense ProxQP), from the equality-constrained guess."""

    def __init__(self, hessian: Matrix, rows: Matrix, tolerance: float) -> None:
        from proxsuite import proxqp
        n, n_in = hessian.shape[0], rows.shape[0]
        self._qp = proxqp.dense.QP(n, 0, n_in, True)
        self._qp.settings.eps_abs = tolerance
        self._qp.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        self._h = _dense(hessian)
        self._a = _dense(rows)
        self._ready = False
        self._solved = proxqp.QPSolverOutput.PROXQP_SOLVED

    def solve(self, q: np.ndarray, low: np.ndarray, high: np.ndarray, row_low: np.ndarray,
              row_high: np.ndarray, warm: Optional[np.ndarray] = None) -> Tuple[np.ndarray, int]:
        args = (None, None, self._a, _finite(row_low), _finite(row_high), _finite(low),
                _finite(high))
        if self._ready:
            self._qp.update(None, q, *args)
        else:
            self._qp.init(self._h, q, *args)
            self._ready = True
        self._qp.solve()
        if self._qp.results.info.status != self._solved:
            raise QpError(f'proxsuite status {self._qp.results.info.status}')
        return np.array(self._qp.results.x, dtype=float), int(self._qp.results.info.iter)


_CLASSES: Dict[str, Type[Any]] = {'daqp': _Daqp, 'osqp': _Osqp, 'proxsuite': _ProxQp}


def make_qp_solver(name: str, hessian: Matrix, rows: Matrix, tolerance: float = 1e-8,
                   **settings: Any) -> Any:
    """
    Return a back-end by name (one of :data:`QP_SOLVERS`) set up for a fixed H and A.

    ``settings`` go to OSQP's ``update_settings`` (e.g. ``eps_abs``); other back-ends take none.

    Its ``solve(q, low, high, row_low, row_high, warm=None)`` returns (x, iterations) or raises
    :class:`QpError`; ``warm`` is accepted for the interface (each back-end warm-starts from
    its own last solve, see the module docstring).
    """
    if name not in _CLASSES:
        raise ValueError(f'unknown QP solver {name!r}; one of {", ".join(QP_SOLVERS)}')
    if settings and name != 'osqp':
        raise ValueError(f'settings {sorted(settings)} apply to osqp only, not {name}')
    return _CLASSES[name](hessian, rows, tolerance, **settings)
