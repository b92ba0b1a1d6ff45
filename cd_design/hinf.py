"""
The H-infinity K-step of the SISO designs: slycot's sb10ad from a known gamma bracket.

:func:`hinf_synthesis` is the K-step of the SISO designs (``cd_design.dk``,
``cd_design.full_block``): slycot's sb10ad (Glover-Doyle), not
``control.hinfsyn``, because hinfsyn starts the gamma bisection at 1e100 (170-240 Riccati solves,
``measured_anchors.md``) when a DK-iteration knows an achievable gamma within a few percent (the
previous controller is admissible for the newly scaled plant: its H-inf norm is a bracket), and
returns the controller at the end of the bisection, next to the singular optimum, with a pole
near -1e6 rad/s that Tustin maps next to z = -1. Here: bisection (``job=1``) from the bracket,
then the controller at (1 + suboptimality) gamma_opt (``job=4``, default 0.1 %), returned as a
continuous :class:`cd_core.lti.Lti` (dt = 0). When sb10ad fails at every margin up to 50 %, the
controller is the bisection's own, next to the singular optimum: that is flagged
(``HinfResult.fallback``) and warned about, never silent. Times in seconds, s in rad/s.
"""

from dataclasses import dataclass
import time
import warnings

from cd_core.lti import Lti
import control as ct
import numpy as np

__all__ = ['HinfResult', 'hinf_synthesis']


@dataclass(frozen=True, eq=False)
class HinfResult:
    """
    A K-step: the continuous controller, gamma_opt, the gamma it was built for, seconds.

    ``fallback`` is '' when the controller was built at the requested suboptimal gamma, else
    why it is the bisection's near-singular one (job=1).
    """

    controller: Lti
    gamma_opt: float
    gamma: float
    seconds: float
    fallback: str = ''


def hinf_synthesis(g: ct.StateSpace, gamma_upper: float, gtol: float = 1e-4,
                   suboptimality: float = 0.001, ncon: int = 1, nmeas: int = 1) -> HinfResult:
    """
    Return an H-inf controller of G by slycot's sb10ad from a known gamma bracket.

    Parameters
    ----------
    g : control.StateSpace
        Generalized plant; the last ``ncon`` inputs are u, the last ``nmeas`` outputs y.
    gamma_upper : float
        An achievable gamma to start the bisection from (doubled until admissible).
    gtol : float
        Bisection tolerance on gamma.
    suboptimality : float
        The controller is built at (1 + suboptimality) gamma_opt (0: at the bisection's end);
        if sb10ad fails there, at 10 and 100 times that margin, else at the bisection's end
        (flagged in ``fallback`` with a RuntimeWarning).
    ncon, nmeas : int
        Numbers of control inputs and measurements.

    """
    from slycot import sb10ad
    from slycot.exceptions import SlycotArithmeticError

    if not 0.0 <= suboptimality < 0.5:
        raise ValueError(f'suboptimality must be in [0, 0.5), got {suboptimality!r}')
    start = time.perf_counter()
    a, b, c, d = (np.asarray(x, float) for x in (g.A, g.B, g.C, g.D))
    dims = (a.shape[0], b.shape[1], c.shape[0], int(ncon), int(nmeas))
    gamma = float(gamma_upper)
    for _ in range(30):
        try:
            out = sb10ad(*dims, gamma, a, b, c, d, job=1, gtol=gtol)
            break
        except SlycotArithmeticError:
            gamma *= 2.0
    else:
        raise RuntimeError(f'sb10ad found no admissible controller up to gamma = {gamma:g}')
    gamma_opt = target = float(out[0])
    margin = float(suboptimality)
    built, error = margin <= 0, ''
    while 0 < margin < 0.5:  # sb10ad may fail near the optimum: back off, else keep job=1's
        try:
            out = sb10ad(*dims, gamma_opt * (1.0 + margin), a, b, c, d, job=4)
            target, built = gamma_opt * (1.0 + margin), True
            break
        except SlycotArithmeticError as err:
            margin, error = margin * 10.0, str(err).strip().splitlines()[0]
    fallback = '' if built else (
        f'sb10ad failed at every margin from {suboptimality:g} to {margin / 10.0:g} above '
        f'gamma_opt = {gamma_opt:.6g} ({error}): the controller is that of the bisection '
        '(job=1), next to the singular optimum')
    if fallback:
        warnings.warn(f'hinf_synthesis: {fallback}', RuntimeWarning, stacklevel=2)
    k = Lti(np.array(out[1], dtype=float), np.array(out[2], dtype=float),
            np.array(out[3], dtype=float), np.array(out[4], dtype=float))
    return HinfResult(k, gamma_opt, target, time.perf_counter() - start, fallback)
