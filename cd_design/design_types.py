"""
The design as a value: its method fields, its summary and its content hash (seed sections 3-5).

:class:`Design` is what :func:`cd_design.design.compute_design` returns and
:mod:`cd_design.design_files` stores: the SVD, the epsilon mask, the discrete mode controllers
and the mu curves, with the method-dependent part (:class:`MethodFields`) and the JSON summary
(:class:`DesignSummary`, the ``design/summary`` topic and design.yaml). Nothing here imports
rclpy.
"""

from dataclasses import dataclass, field, fields
import hashlib
import json
import math
from typing import Any, Dict, List, Optional, Tuple, Union

from cd_core.lti_bank import SisoBank
from cd_core.weights import Weights
from cd_design.method_names import IMC_DESIGN_METHODS
from cd_design.sampled_report import SampledReport
import numpy as np
from numpy.typing import ArrayLike

__all__ = ['ANALYSIS_NOTE', 'Design', 'DesignSummary', 'InfoValue', 'MAX_COND_A',
           'MethodFields', 'design_hash', 'mode_cond_a', 'read_only']

#: 1-D extras up to this size also go into the summary's ``details`` as lists.
_SUMMARY_LIST_SIZE = 32
#: How the summary's figures are labelled: which analysis guards the loop that runs.
ANALYSIS_NOTE = ('sampled: the loop as it runs (discrete controller, ZOH plant with its dead '
                 'time, mu up to Nyquist) as the upper bound that holds for every stable LTI '
                 'perturbation (bound: exact_lti_upper), which every check uses; beside it '
                 'constant_hold_*: Delta constant through the hold (a lower bound; mu_gap the '
                 'difference); mu_peak, mu_rs_peak and lambda_rs_limit_s at the top level: the '
                 'continuous analysis of the paper (seed section 4) at the same lambda')
#: Largest cond(A) of a stored mode controller before the design is flagged (issue 11).
MAX_COND_A = 1e8
#: A JSON scalar of ``Design.info``.
InfoValue = Union[str, int, float, bool]


@dataclass(frozen=True, eq=False)
class MethodFields:
    """
    The fields of a :class:`Design` that depend on the method (IMC, DK, full block).

    Attributes are those of :class:`Design` with the same names; every array is read-only.
    """

    modes: SisoBank
    lambda_s: float
    lambda_rs_limit_s: float
    omega_rad_s: np.ndarray
    mu: np.ndarray
    mu_rs: np.ndarray
    d_scales: np.ndarray
    mu_peak: float
    mu_peak_omega_rad_s: float
    extras: Dict[str, np.ndarray] = field(default_factory=dict)
    info: Dict[str, InfoValue] = field(default_factory=dict)
    sampled: Optional[SampledReport] = None
    flags: Tuple[str, ...] = ()
    mu_rs_peak: Optional[float] = None  # refined; None: the grid maximum of mu_rs

    def as_kwargs(self) -> Dict[str, Any]:
        """Return the fields by name (shallow: the arrays are shared, not copied)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class DesignSummary:
    """
    The summary of a design, as published on design/summary and written to design.yaml.

    Times in seconds (``lambda_min`` in minutes). ``lambda_s``, ``lambda_min`` and
    ``lambda_rs_limit_s`` are None without a value (NaN); the full-order methods have no single
    lambda, so :meth:`to_dict` leaves the lambda keys out and adds ``lambda_note`` and
    ``details`` (their ``info`` and short 1-D ``extras``). ``peak_at_grid_end``: the continuous
    mu or mu_rs maximum is the first or last grid point (``sampled`` has its own flag).
    """

    method: str
    form: str
    lambda_s: Optional[float]
    lambda_min: Optional[float]
    epsilon: float
    sample_time_s: float
    n_controlled: int
    n_modes: int
    n_lanes: int
    n_actuators: int
    mu_peak: float
    mu_peak_omega_rad_s: float
    mu_rs_peak: float
    lambda_rs_limit_s: Optional[float]
    sigma_max: float
    sigma_min_controlled: float
    theta_s: float
    tau_s: float
    tau_p_s: float
    weights: Dict[str, float]
    model_name: str
    model_fingerprint: str
    design_hash: str
    details: Optional[Dict[str, Union[InfoValue, List[float]]]] = None
    sampled: Optional[Dict[str, Any]] = None
    flags: Tuple[str, ...] = ()
    controller_cond_a: float = 1.0
    peak_at_grid_end: bool = False

    def to_dict(self) -> Dict[str, Any]:
        """Return the JSON-serializable mapping (strict JSON: no NaN)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != 'details'}
        out['weights'] = dict(self.weights)
        out['flags'] = list(self.flags)
        out['analysis'] = ANALYSIS_NOTE
        if self.method not in IMC_DESIGN_METHODS:
            # No single lambda: leave the keys out (a consumer keeps its own lambda).
            for key in ('lambda_s', 'lambda_min'):
                out.pop(key)
            out['lambda_note'] = f'the lambda parameter is not used by {self.method}'
            out['details'] = dict(self.details or {})
        elif self.details:  # an IMC design's dead-time compensation delays
            out['details'] = dict(self.details)
        return out


@dataclass(frozen=True, eq=False)
class Design:
    """
    A complete SVD controller design K = V Sigma_K U^T (eq. 14) with its robustness figures.

    Attributes
    ----------
    method : str
        One of :data:`DESIGN_METHODS`.
    u, v : numpy.ndarray
        The static decouplers U (m x r) and V (n x r).
    sigma : numpy.ndarray
        Singular values of P_CD, shape (r,).
    controlled : numpy.ndarray
        Boolean mask sigma > epsilon, shape (r,).
    modes : SisoBank
        The r discrete mode controllers; input U^T (y_target - y), output the mode move
        (see :mod:`cd_design.siso`); zero rows for uncontrolled modes.
    lambda_s, epsilon, sample_time_s : float
        IMC time constant (s; NaN for the full-order methods), the controllability threshold,
        the sample time (s).
    weights : Weights
        w_I, w_O, w_P (tau_p is ``weights.tau_p_s``).
    omega_rad_s, mu, mu_rs : numpy.ndarray
        Frequency grid (rad/s) and the robust-performance and robust-stability mu over it.
    d_scales : numpy.ndarray
        The optimal D-scales of the robust-performance mu, shape (N, 3).
    mu_peak, mu_peak_omega_rad_s, mu_rs_peak : float
        Peaks over frequency (and where the robust-performance peak is); refined between grid
        points for the IMC methods, the grid maxima otherwise.
    lambda_rs_limit_s : float
        The fastest robustly stable lambda (s) of eq. (35) for this form and these weights
        (NaN for the full-order methods).
    theta_s, tau_s : float
        The model's dead time and time constant (s).
    model_name, model_fingerprint : str
        The model's name and :meth:`CdModel.fingerprint`.
    design_hash : str
        SHA-256 over everything above that defines the controller (see :func:`design_hash`).
    extras : dict of str to numpy.ndarray
        Method-specific float arrays (``dk_full_order``: ``mu_per_step``, ``gamma_per_step``;
        ``full_block``: ``lambda_per_mode_s``, ``mode_peaks``, ``sweep_*``), see
        :mod:`cd_design.methods`; empty for the IMC methods.
    info : dict of str to scalar
        Method-specific JSON scalars (order, d1, d2, design_model, ...); empty for IMC.
    sampled : SampledReport
        The sampled loop's figures (:mod:`cd_design.sampled_report`): what guards the loop.
    flags : tuple of str
        What the design did not do as asked (a fallback of the method, each warned about).

    """

    method: str
    u: np.ndarray
    v: np.ndarray
    sigma: np.ndarray
    controlled: np.ndarray
    modes: SisoBank
    lambda_s: float
    epsilon: float
    sample_time_s: float
    weights: Weights
    omega_rad_s: np.ndarray
    mu: np.ndarray
    mu_rs: np.ndarray
    d_scales: np.ndarray
    mu_peak: float
    mu_peak_omega_rad_s: float
    mu_rs_peak: float
    lambda_rs_limit_s: float
    theta_s: float
    tau_s: float
    model_name: str
    model_fingerprint: str
    design_hash: str = field(default='')
    extras: Dict[str, np.ndarray] = field(default_factory=dict)
    info: Dict[str, InfoValue] = field(default_factory=dict)
    sampled: Optional[SampledReport] = None
    flags: Tuple[str, ...] = ()

    @property
    def form(self) -> str:
        """Return the IMC controller form, ``pi`` or ``pid`` ('' for the other methods)."""
        return self.method.split('_', 1)[1] if self.method in IMC_DESIGN_METHODS else ''

    @property
    def tau_p_s(self) -> float:
        """Return tau_p of the performance weight, seconds."""
        return self.weights.tau_p_s

    @property
    def n_controlled(self) -> int:
        """Return the number of controlled modes."""
        return int(np.count_nonzero(self.controlled))

    @property
    def peak_at_grid_end(self) -> bool:
        """Return True when the maximum of mu or mu_rs is the first or last grid point."""
        return any(curve.size > 0 and int(np.argmax(curve)) in (0, curve.size - 1)
                   for curve in (np.asarray(self.mu), np.asarray(self.mu_rs)))

    def new_mode_bank(self) -> SisoBank:
        """Return an independent copy of the mode controllers with zero state."""
        return SisoBank.from_rows(self.modes.to_rows(), self.sample_time_s)

    def summary(self) -> DesignSummary:
        """Return the design's summary: design/summary and design.yaml hold its ``to_dict``."""
        sig = self.sigma[self.controlled]
        details: Optional[Dict[str, Union[InfoValue, List[float]]]] = None
        if self.method not in IMC_DESIGN_METHODS:
            details = dict(self.info)
            details.update({key: [float(x) for x in value] for key, value in
                            sorted(self.extras.items())
                            if value.ndim == 1 and value.size <= _SUMMARY_LIST_SIZE})
        elif 'beam_delay_samples' in self.extras:  # a controller checks them on the topic
            details = {key: [float(x) for x in self.extras[key]]
                       for key in ('beam_delay_samples', 'measurement_delay_samples')}
        return DesignSummary(
            method=self.method, form=self.form, lambda_s=_finite(self.lambda_s),
            lambda_min=_finite(self.lambda_s / 60.0), epsilon=float(self.epsilon),
            sample_time_s=float(self.sample_time_s), n_controlled=self.n_controlled,
            n_modes=int(self.sigma.size), n_lanes=int(self.u.shape[0]),
            n_actuators=int(self.v.shape[0]), mu_peak=float(self.mu_peak),
            mu_peak_omega_rad_s=float(self.mu_peak_omega_rad_s),
            mu_rs_peak=float(self.mu_rs_peak), lambda_rs_limit_s=_finite(self.lambda_rs_limit_s),
            sigma_max=float(self.sigma[0]) if self.sigma.size else 0.0,
            sigma_min_controlled=float(sig.min()) if sig.size else 0.0,
            theta_s=float(self.theta_s), tau_s=float(self.tau_s), tau_p_s=float(self.tau_p_s),
            weights=self.weights.to_dict(), model_name=self.model_name,
            model_fingerprint=self.model_fingerprint, design_hash=self.design_hash,
            details=details, sampled=None if self.sampled is None else self.sampled.to_dict(),
            flags=tuple(self.flags), controller_cond_a=mode_cond_a(self.modes, self.controlled),
            peak_at_grid_end=self.peak_at_grid_end)


def mode_cond_a(modes: SisoBank, controlled: np.ndarray) -> float:
    """
    Return the largest cond(A) (2-norm) of the controlled modes' controllers (1 if none).

    Padding states (zero rows and columns of A, B and C: a PID with theta = 0 is a PI padded to
    order 2) are left out; capped at 1e300 (a singular A) for strict JSON.
    """
    worst, seen = 1.0, set()
    for i in np.flatnonzero(np.asarray(controlled, bool)) if modes.order else ():
        a = modes.a[i]
        used = ((modes.b[i] != 0) | (modes.c[i] != 0) | np.any(a != 0, axis=0)
                | np.any(a != 0, axis=1))
        key = (a.tobytes(), used.tobytes())  # the IMC modes share one A: one cond
        if np.any(used) and key not in seen:
            seen.add(key)
            worst = max(worst, float(np.linalg.cond(a[np.ix_(used, used)])))
    return min(worst, 1e300)


def _finite(value: float) -> Optional[float]:
    """Return ``value`` as a float, or None for NaN/inf (strict JSON)."""
    value = float(value)
    return value if math.isfinite(value) else None


def design_hash(design: Design) -> str:
    """Return the SHA-256 hex digest of the controller-defining content of ``design``."""
    digest = hashlib.sha256(b'cd_design/1')
    scalars = {'method': design.method, 'lambda_s': float(design.lambda_s).hex(),
               'epsilon': float(design.epsilon).hex(),
               'sample_time_s': float(design.sample_time_s).hex(),
               'weights': {k: float(v).hex() for k, v in design.weights.to_dict().items()},
               'model_fingerprint': design.model_fingerprint}
    digest.update(json.dumps(scalars, sort_keys=True).encode())
    arrays = [design.u, design.v, design.sigma, design.controlled.astype(np.uint8),
              design.modes.to_rows()]
    if design.info or design.extras:  # IMC designs keep their version-1 hash
        digest.update(json.dumps(design.info, sort_keys=True).encode())
        for key in sorted(design.extras):
            digest.update(key.encode())
            arrays.append(np.asarray(design.extras[key], dtype=float))
    for array in arrays:
        digest.update(str(array.shape).encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def read_only(array: ArrayLike) -> np.ndarray:
    """Return a read-only copy of ``array`` (a design is a value)."""
    out = np.array(array)
    out.setflags(write=False)
    return out
