"""
Anti-windup gains of a bank of SISO controllers: the observer form of Astrom and Wittenmark.

A controller x[k+1] = A x + B e, v = C x + D e whose output v is cut by the actuator limits to
the realized move u_r runs, with a gain L per channel, as

    x[k+1] = A x + B e + L (u_r - v) = (A - L C) x + (B - L D) e + L u_r,

so every state is corrected from the realized move, and nothing changes while no limit binds
(u_r = v). The poles of A - L C (the roots of the observer polynomial A_o) govern the state
while the actuators are held; :func:`anti_windup_gains` chooses L per channel:

- ``hanus``: D != 0 and every zero of the controller inside the unit circle: L = B / D, so
  A - L C = A - B C / D has the controller's zeros as poles. This is the conditioning technique
  of Hanus (the realized move fed back as the error that would have produced it); it is what
  the IMC-PI and IMC-PID banks use (PI: one pole at 1 - T / tau_I).
- ``observer``: D = 0, or a zero on or outside the unit circle (then Hanus's A - B C / D is
  unstable, e.g. the ``sampled`` DK controller, a zero at |z| = 1.05): L is the gain of the
  steady-state Kalman predictor of the controller's own realization for unit state noise and a
  measurement noise ``r`` |C|^2, L = A P C^T / (C P C^T + r |C|^2) with P from the discrete
  Riccati equation. A - L C is then stable whatever the realization; in a balanced realization
  (what ``cd_design.realization`` stores) unit state noise weighs each state by its Hankel
  importance, so the strongly observable modes move, the near-integrator of a DK controller
  (z = 0.99987) first, while weakly observable states keep nearly their own stable poles and
  L stays small (|L| < 1 for the paper's DK controller; a prescribed placement of every pole
  needed gains of 1e4..1e6 for those states and made the saturated loop worse). For that
  controller the poles of A - L C are at most 0.953 (its own next-slowest pole, kept). r = 1e-2
  is the cheap-measurement end (1e-4 gives the same poles).

L is computed once per bank (when the controller's modes are set), channels that share A and
the direction of C share one Riccati solution: for C_i = C / s_i, L_i = s_i L. Times in seconds.
"""

from typing import Dict, NamedTuple, Tuple
import warnings

from cd_core.lti_bank import SisoBank
import numpy as np

__all__ = ['AntiWindup', 'anti_windup_gains', 'checked_gains', 'MEASUREMENT_WEIGHT',
           'SLOW_OBSERVER_POLE']

#: r of the observer channels' Kalman predictor (relative to |C|^2, unit state noise).
MEASUREMENT_WEIGHT = 1e-2
#: |D| below this counts as no feedthrough.
_TINY_FEEDTHROUGH = 1e-12
#: Largest |zero| that keeps Hanus's form (a zero closer to the unit circle is as bad as one on).
_HANUS_MAX_ZERO = 1.0 - 1e-9


class AntiWindup(NamedTuple):
    """The gains L (c, q), each channel's form, the largest |pole| of A - L C (all, observer)."""

    gains: np.ndarray
    forms: Tuple[str, ...]
    max_pole: float
    observer_max_pole: float = 0.0


def _hanus_channels(bank: SisoBank) -> np.ndarray:
    """Return the mask of channels with D != 0 and every zero (of A - B C / D) in |z| < 1."""
    has_d: np.ndarray = np.abs(bank.d) > _TINY_FEEDTHROUGH
    if bank.order == 0 or not np.any(has_d):
        return has_d
    d = np.where(has_d, bank.d, 1.0)
    zeros = np.linalg.eigvals(bank.a - bank.b[:, :, None] * bank.c[:, None, :] / d[:, None, None])
    inside: np.ndarray = np.max(np.abs(zeros), axis=1) < _HANUS_MAX_ZERO
    return np.asarray(has_d & inside)


def _kalman_gain(a: np.ndarray, c: np.ndarray, weight: float) -> np.ndarray:
    """Return L = A P C^T / (C P C^T + r |C|^2), P of the DARE with unit state noise."""
    from scipy import linalg  # lazily: IMC banks never need it

    r = weight * float(c @ c)
    p = linalg.solve_discrete_are(a.T, c[:, None], np.eye(a.shape[0]), np.array([[r]]))
    return np.asarray(a @ p @ c / (c @ p @ c + r))


def anti_windup_gains(bank: SisoBank, weight: float = MEASUREMENT_WEIGHT) -> AntiWindup:
    """
    Return the anti-windup gains L of every channel of a discrete controller bank.

    Parameters
    ----------
    bank : SisoBank
        The mode controllers; all-zero channels (uncontrolled modes) get L = 0.
    weight : float
        r of the ``observer`` channels' Kalman predictor, relative to |C|^2 (module notes).

    Raises
    ------
    ValueError
        When a channel's A - L C is not stable (a mode on the unit circle that the output does
        not see), or for a bad weight.

    """
    if not (np.isfinite(weight) and weight > 0):
        raise ValueError(f'the anti-windup measurement weight must be > 0, got {weight!r}')
    hanus = _hanus_channels(bank)
    active = np.any(bank.c != 0.0, axis=1) if bank.order else np.zeros(bank.channels, bool)
    gains = np.zeros((bank.channels, bank.order))
    gains[hanus & active] = (bank.b / np.where(hanus, bank.d, 1.0)[:, None])[hanus & active]
    forms = np.where(hanus, 'hanus', 'none').astype(object)
    cache: Dict[bytes, Tuple[np.ndarray, np.ndarray]] = {}
    for i in np.flatnonzero(active & ~hanus):
        a, c = bank.a[i], bank.c[i]
        key = a.tobytes() + np.round(c / np.linalg.norm(c), 10).tobytes()
        if key not in cache:
            try:
                cache[key] = (_kalman_gain(a, c, weight), c)
            except (ValueError, np.linalg.LinAlgError) as err:
                raise ValueError(f'mode {i}: no anti-windup observer gain ({err})') from err
        gain, c_ref = cache[key]
        gains[i] = gain * float(c_ref @ c_ref) / float(c_ref @ c)  # C_i = C_ref / s: L_i = s L
        forms[i] = 'observer'
    max_pole = observer_max = 0.0
    if bank.order and np.any(active):
        closed = bank.a[active] - gains[active][:, :, None] * bank.c[active][:, None, :]
        poles = np.max(np.abs(np.linalg.eigvals(closed)), axis=1)
        max_pole = float(poles.max())
        observer = forms[active] == 'observer'
        observer_max = float(poles[observer].max()) if np.any(observer) else 0.0
        if not max_pole < 1.0:
            worst = int(np.flatnonzero(active)[np.argmax(poles)])
            raise ValueError(f'mode {worst}: the anti-windup form A - L C has a pole at '
                             f'|z| = {max_pole:.6g} >= 1 (a mode its output does not see)')
    return AntiWindup(gains, tuple(str(f) for f in forms), max_pole, observer_max)


#: An observer-form pole of A - L C at least this slow (|z|) winds up for hours: warned about.
SLOW_OBSERVER_POLE = 0.999


def checked_gains(bank: SisoBank, stacklevel: int = 2) -> np.ndarray:
    """
    Return the bank's anti-windup gains L (c, q); warn when A - L C keeps a pole near z = 1.

    ``stacklevel`` is the warning's, counted from the caller of this function.
    """
    result = anti_windup_gains(bank)
    if result.observer_max_pole >= SLOW_OBSERVER_POLE:
        warnings.warn(f'anti-windup: A - L C keeps a pole at |z| = '
                      f'{result.observer_max_pole:.6f}, so a '
                      'mode state winds up while a limit binds (an ill-conditioned controller '
                      'realization, e.g. a design file written before the DK controllers were '
                      'stored balanced: compute the design again)', RuntimeWarning,
                      stacklevel=stacklevel + 1)
    return result.gains
