"""
The mode error U^T e of the SVD controller: dense, or through the sparse interaction matrix.

For the economy SVD P_CD = U S V^T of the interaction matrix (eq. 2), U = P_CD V S^-1, so

    U^T e = S^-1 V^T (P_CD^T e)

exactly. A CD interaction matrix is sparse: each actuator reaches a few dozen lanes (11.5 % of
the paper machine's entries, 0.76 % of the 10,000 x 1,000 machine's). The factored form reads
nnz(P_CD) + n r values per sample instead of the m r of U; at 10,000 x 1,000 that is 0.9 + 8 MB
against 80 MB, and the product takes 0.67 ms instead of 5.7 ms (``bench/bench_controller.py``).

It runs only where it pays and only when it is right:

- its memory traffic is at most ``MAX_TRAFFIC_RATIO`` of the dense product's (at 650 x 130 it is
  0.37: scipy's sparse product then costs more than it saves, so the paper machine stays dense);
- U is P_CD V S^-1 to ``MATCH_RTOL`` (the design's U and V are of this matrix, with the modes'
  sigma_i = u_i^T P_CD v_i > 0, also with zones off control, whose columns of V are zero);
- the products are float64.

Otherwise U^T e is the dense product, and :attr:`ModeProjection.reason` says why.
"""

from typing import Any, Optional, Tuple

import numpy as np

__all__ = ['MATCH_RTOL', 'MAX_TRAFFIC_RATIO', 'ModeProjection']

#: Largest max |P_CD V S^-1 - U| accepted for the factored form (U has unit columns).
MATCH_RTOL = 1e-9
#: Largest ratio of the factored form's bytes per sample to the dense product's.
MAX_TRAFFIC_RATIO = 0.25


class ModeProjection:
    """
    U^T e, for a lane error e (m,), as a mode error (r,) in float64.

    Parameters
    ----------
    u_matrix : numpy.ndarray
        U (m x r) in the products' precision (float64 or float32).
    v_matrix : numpy.ndarray
        V (n x r), float64.
    interaction : numpy.ndarray, optional
        P_CD (m x n) of which U and V are the SVD; None: the dense product.

    """

    def __init__(self, u_matrix: np.ndarray, v_matrix: np.ndarray,
                 interaction: Optional[np.ndarray] = None) -> None:
        self._u = u_matrix
        #: The P_CD given (None: dense by request), kept for new U and V of the same machine.
        self.interaction = interaction
        # (P_CD^T as CSR, S^-1 V^T) when factored.
        self._factors: Optional[Tuple[Any, np.ndarray]] = None
        #: Why the product is dense ('' when factored).
        self.reason = self._factor(np.asarray(v_matrix, dtype=float), interaction)

    @property
    def factored(self) -> bool:
        """Return whether U^T e runs as S^-1 V^T (P_CD^T e)."""
        return self._factors is not None

    @property
    def summary(self) -> str:
        """Return 'factored' or 'dense (why)', as ``controller/status`` reports it."""
        return 'factored' if self.factored else f'dense ({self.reason})'

    def _factor(self, v_matrix: np.ndarray, interaction: Optional[np.ndarray]) -> str:
        """Set up the factored form if it pays and is right; return why not ('' if it is)."""
        if interaction is None:
            return 'no interaction matrix given'
        if self._u.dtype != np.float64:
            return 'float32 products'
        g = np.asarray(interaction, dtype=float)
        (m, r), n = self._u.shape, v_matrix.shape[0]
        if g.shape != (m, n):
            return (f'interaction matrix {g.shape} does not fit U {self._u.shape}, '
                    f'V {v_matrix.shape}')
        traffic = (12.0 * np.count_nonzero(g) + 8.0 * n * r) / (8.0 * m * r)
        if traffic > MAX_TRAFFIC_RATIO:
            return (f'the sparse form would read {traffic:.2f} of the bytes of the dense '
                    f'product (> {MAX_TRAFFIC_RATIO})')
        import scipy.sparse  # here: 0.3 s of import that a dense controller does not need
        gt = scipy.sparse.csr_matrix(g.T)
        gv = np.asarray(gt.T @ v_matrix)  # P_CD V (m x r)
        sigma = np.einsum('ij,ij->j', self._u, gv)
        if not np.all(sigma > 0.0):
            return 'a mode has sigma <= 0 for this interaction matrix'
        scaled_v = v_matrix / sigma
        mismatch = float(np.max(np.abs(gv / sigma - self._u)))
        if not mismatch <= MATCH_RTOL:
            return f'U is not P_CD V S^-1 (max deviation {mismatch:.1e} > {MATCH_RTOL:g})'
        self._factors = (gt, np.ascontiguousarray(scaled_v.T))
        return ''

    def __call__(self, lane_error: np.ndarray) -> np.ndarray:
        """Return U^T e (r,), float64."""
        factors = self._factors
        if factors is not None:
            return np.asarray(factors[1] @ (factors[0] @ lane_error))
        dense: np.ndarray = (self._u.T @ lane_error).astype(float, copy=False)
        return dense
