"""
Norms and stability of the closed loop F_l(G, K) of a generalized plant and a controller.

``hinf_norm`` is ||F_l(G, K)||_inf by slycot's ab13dd (through ``control.norm``), inf for an
unstable loop; ``closed_loop_stable`` checks the poles of F_l(G, K) (u = K y).
"""

from typing import Union

from cd_core.lti import Abcd, Lti
import control as ct
import numpy as np

__all__ = ['closed_loop_stable', 'hinf_norm']


def _continuous(k: Union[Lti, Abcd]) -> ct.StateSpace:
    """Return K as a python-control system; refuse a discrete :class:`Lti`."""
    system = k if isinstance(k, Lti) else Lti(*k)
    return ct.ss(*system.require_continuous('the controller of a continuous loop'))


def closed_loop_stable(g: ct.StateSpace, k: Union[Lti, Abcd]) -> bool:
    """Return whether F_l(G, K) (u = K y) has all its poles in the open left half plane."""
    return bool(np.all(np.linalg.eigvals(g.lft(_continuous(k)).A).real < 0))


def hinf_norm(g: ct.StateSpace, k: Union[Lti, Abcd]) -> float:
    """Return ||F_l(G, K)||_inf (slycot ab13dd via ``control.norm``), inf if unstable."""
    if not closed_loop_stable(g, k):
        return float(np.inf)
    return float(ct.norm(g.lft(_continuous(k)), p='inf', tol=1e-6, print_warning=False))
