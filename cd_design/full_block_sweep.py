"""
mu against epsilon for the full-block design, seed section 5.4: the tool to pick epsilon.

Modes with sigma_i > epsilon are controlled, so with sigma sorted in descending order every
possible set of controlled modes is the k largest (k = 1..r). With the scale table g(e, d2) of
:mod:`cd_design.full_block_scales` the shared-scale objective of each set is
max_{i <= k} g(d1 / sigma_i, d2), plus sigma_{k+1} (d2 / d1) max_omega |w_O p| for the
uncontrolled modes (:mod:`cd_design.full_block`). One pass over a (log d1, log d2) grid with a
running maximum over the modes gives all r minima at once; each is then refined in d1 (bounded
Brent, d2 kept). :func:`cd_design.full_block.full_block_design` builds the controllers of one
chosen epsilon.
"""

from dataclasses import dataclass
from typing import Optional

from cd_core.weights import Weights
from cd_design.full_block_scales import scale_table, ScaleTable, shared_scale_objective
import numpy as np
from scipy.optimize import minimize_scalar

__all__ = ['EpsilonSweep', 'mu_against_epsilon']


@dataclass(frozen=True, eq=False)
class EpsilonSweep:
    """
    mu against epsilon: the best shared-scale mu for every possible set of controlled modes.

    Entry j: epsilon[j] = sigma_(j+2) (0 for the last), which controls exactly the
    n_controlled[j] = j + 1 largest modes; mu[j], d1[j], d2[j] from the scale table.
    """

    epsilon: np.ndarray
    n_controlled: np.ndarray
    mu: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    sigma: np.ndarray
    controller: str
    include_uncontrolled: bool


def mu_against_epsilon(sigma: np.ndarray, theta_s: float, tau_s: float, weights: Weights,
                       controller: str = 'imc_pi', include_uncontrolled: bool = True,
                       table: Optional[ScaleTable] = None) -> EpsilonSweep:
    """Return the :class:`EpsilonSweep` of the singular values ``sigma`` (tool to pick epsilon)."""
    sig = np.sort(np.asarray(sigma, dtype=float))[::-1]
    sig = sig[sig > 0]
    table = scale_table(theta_s, tau_s, weights, controller) if table is None else table
    n = sig.size
    log_d1 = np.linspace(table.log_e[0] + np.log(sig[-1]), table.log_e[-1] + np.log(sig[0]),
                         321)
    best = np.full(n, np.inf)
    arg = np.zeros((n, 2))
    for ld in table.log_d2:
        vals = table(log_d1[:, None] - np.log(sig)[None, :], ld)  # (N1, n)
        running = np.maximum.accumulate(vals, axis=1)             # modes 1..k controlled
        if include_uncontrolled:
            nxt = np.append(sig[1:], 0.0)
            unc = nxt[None, :] * np.exp(ld - log_d1)[:, None] * table.w_o_p_peak
            running = np.maximum(running, unc)
        j = np.argmin(running, axis=0)
        value = running[j, np.arange(n)]
        better = value < best
        best[better] = value[better]
        arg[better] = np.stack([log_d1[j], np.full(n, ld)], axis=1)[better]
    step = log_d1[1] - log_d1[0]
    for k in range(n):  # refine d1 between the neighbouring grid points (d2 kept)
        sig_next = float(sig[k + 1]) if (include_uncontrolled and k + 1 < n) else 0.0
        sol = minimize_scalar(
            lambda l1: shared_scale_objective(table, np.array([l1, arg[k, 1]]), sig[:k + 1],
                                              sig_next),
            bounds=(arg[k, 0] - step, arg[k, 0] + step), method='bounded',
            options={'xatol': 1e-5})
        if sol.fun < best[k]:
            best[k], arg[k, 0] = sol.fun, sol.x
    return EpsilonSweep(np.append(sig[1:], 0.0), np.arange(1, n + 1), best, np.exp(arg[:, 0]),
                        np.exp(arg[:, 1]), sig, table.controller, include_uncontrolled)
