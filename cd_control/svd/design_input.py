"""
The design as the controller receives it: validated decouplers, singular values and summary.

A design reaches the svd_controller node either as the latched topics of the design node
(``design/U``, ``design/V``, ``design/sigma``, ``design/modes``, ``design/summary``) or as a
design file. Either way it becomes a :class:`ControllerDesign`, checked against the controller's
own model: shapes, finiteness, orthonormality, and the model fingerprint. A design that fails is
refused with the reason and the previous one stays. Nothing here imports rclpy.
"""

from dataclasses import dataclass
import json
import math
from typing import Any, Dict, List, Mapping, Optional

from cd_core.compensation import dynamics_compensation
from cd_core.lti_bank import SisoBank
from cd_core.model import CdModel, ModelError
from cd_core.weights import Weights
from cd_design.design import Design
from cd_design.siso import IMC_FORMS, imc_mode_bank, imc_parameters
from cd_design.svd import controlled_modes
import numpy as np

__all__ = ['ControllerDesign', 'DELAY_KEYS', 'DesignRejected', 'IMC_METHODS', 'check_summary',
           'parse_summary']

#: Design methods whose mode controllers the controller rebuilds itself for a live lambda.
IMC_METHODS = ('imc_pi', 'imc_pid')
_ORTHO_TOL = 1e-6
#: Summary fields that must be finite numbers when present.
_SUMMARY_NUMBERS = ('lambda_s', 'epsilon', 'sample_time_s')
#: The design's dead-time compensation (:mod:`cd_design.stacked`): samples per beam, measurement.
DELAY_KEYS = ('beam_delay_samples', 'measurement_delay_samples')


class DesignRejected(ValueError):
    """A design the controller will not run, with the reason."""


def parse_summary(text: str) -> Dict[str, Any]:
    """Return the summary dict of a ``design/summary`` JSON string, or raise DesignRejected."""
    try:
        summary = json.loads(text)
    except (TypeError, ValueError) as err:
        raise DesignRejected(f'design/summary is not JSON: {err}') from err
    if not isinstance(summary, dict):
        raise DesignRejected('design/summary is not a JSON object')
    return summary


def check_summary(summary: Mapping[str, Any]) -> None:
    """
    Check the summary fields the controller uses; raise DesignRejected naming a bad one.

    Absent fields (and a null ``lambda_s``) are fine: the controller keeps its own values.
    Present ones must have the types the design node writes: finite numbers, an integer mode
    count, string names and weights that make the uncertainty and performance weights.
    """
    for key in _SUMMARY_NUMBERS:
        value = summary.get(key)
        if value is None and key == 'lambda_s':
            continue  # the full-order methods have no single lambda
        if key in summary and (isinstance(value, bool) or not isinstance(value, (int, float))
                               or not math.isfinite(value)):
            raise DesignRejected(f'design/summary {key} must be a finite number, got {value!r}')
    n_modes = summary.get('n_modes')
    if 'n_modes' in summary and (isinstance(n_modes, bool) or not isinstance(n_modes, int)):
        raise DesignRejected(f'design/summary n_modes must be an integer, got {n_modes!r}')
    for key in ('method', 'form', 'design_hash', 'model_fingerprint'):
        if key in summary and not isinstance(summary[key], str):
            raise DesignRejected(f'design/summary {key} must be a string, got {summary[key]!r}')
    details = summary.get('details')
    for key in DELAY_KEYS:
        value = summary.get(key, details.get(key) if isinstance(details, dict) else None)
        if value is not None and (not isinstance(value, list) or not all(
                isinstance(k, (int, float)) and not isinstance(k, bool) and math.isfinite(k)
                and k >= 0 and k == round(k) for k in value)):
            raise DesignRejected(f'design/summary {key} must be a list of whole numbers of '
                                 f'samples >= 0, got {value!r}')
    if 'weights' in summary:
        if not isinstance(summary['weights'], dict):
            raise DesignRejected('design/summary weights must be an object, got '
                                 f"{summary['weights']!r}")
        try:
            Weights.from_dict(summary['weights'])
        except (TypeError, ValueError) as err:
            raise DesignRejected(f'design/summary weights: {err}') from err


@dataclass(frozen=True)
class ControllerDesign:
    """
    A validated SVD design: K = V diag(k_i) U^T (seed eq. 14).

    Attributes
    ----------
    u, v : numpy.ndarray
        Decouplers, (m, r) and (n, r), orthonormal columns.
    sigma : numpy.ndarray
        Singular values (r,), non-increasing.
    modes : numpy.ndarray or None
        Rows of the design's discrete mode controllers (:meth:`SisoBank.to_rows`), if sent.
    summary : dict
        The design summary (method, lambda_s, epsilon, weights, design_hash, ...).

    """

    u: np.ndarray
    v: np.ndarray
    sigma: np.ndarray
    modes: Optional[np.ndarray]
    summary: Dict[str, Any]

    @property
    def method(self) -> str:
        """Return the design method."""
        return str(self.summary.get('method', ''))

    @property
    def design_hash(self) -> str:
        """Return the design's hash ('' if it has none)."""
        return str(self.summary.get('design_hash', ''))

    @classmethod
    def from_design(cls, design: Design, model: CdModel) -> 'ControllerDesign':
        """Return the validated controller view of a computed or loaded :class:`Design`."""
        summary = design.summary().to_dict()
        for key in DELAY_KEYS:  # the file's extras; the summary lists them for some methods
            if key in design.extras:
                summary.setdefault(key, [float(k) for k in design.extras[key]])
        return cls.from_arrays(design.u, design.v, design.sigma, design.modes.to_rows(),
                               summary, model)

    @classmethod
    def from_arrays(cls, u: np.ndarray, v: np.ndarray, sigma: np.ndarray,
                    modes: Optional[np.ndarray], summary: Mapping[str, Any],
                    model: CdModel) -> 'ControllerDesign':
        """
        Check received arrays against the controller's model and return the design.

        Raises
        ------
        DesignRejected
            Naming the first problem: a shape, a non-finite value, columns that are not
            orthonormal, a design made for another model, mode controllers that do not make
            a bank, or a summary field of the wrong type (:func:`check_summary`).

        """
        m, n = model.n_lanes, model.n_actuators
        u, v, sigma = (np.asarray(x, dtype=float) for x in (u, v, sigma))
        if u.ndim != 2 or u.shape[0] != m:
            raise DesignRejected(f'design/U is {u.shape}, expected {m} rows (lanes of model '
                                 f"'{model.name}')")
        r = u.shape[1]
        if v.shape != (n, r):
            raise DesignRejected(f'design/V is {v.shape}, expected ({n}, {r})')
        if sigma.shape != (r,):
            raise DesignRejected(f'design/sigma has shape {sigma.shape}, expected ({r},)')
        for name, x in (('U', u), ('V', v), ('sigma', sigma)):
            if not np.all(np.isfinite(x)):
                raise DesignRejected(f'design/{name} holds NaN or Inf')
        if np.any(sigma < 0) or np.any(np.diff(sigma) > 1e-12 * max(1.0, float(sigma[0]))):
            raise DesignRejected('design/sigma must be non-negative and non-increasing')
        for name, x in (('U', u), ('V', v)):
            error = np.max(np.abs(x.T @ x - np.eye(r)), initial=0.0)
            if error > _ORTHO_TOL:
                raise DesignRejected(f'design/{name} columns are not orthonormal '
                                     f'(max |X^T X - I| = {error:.2e})')
        fingerprint = summary.get('model_fingerprint')
        if fingerprint and fingerprint != model.fingerprint():
            raise DesignRejected(f"design was made for model '{summary.get('model_name')}' "
                                 f"({str(fingerprint)[:12]}), not for '{model.name}' "
                                 f'({model.fingerprint()[:12]})')
        if modes is not None:
            modes = np.asarray(modes, dtype=float)
            if modes.ndim != 2 or modes.shape[0] != r or not np.all(np.isfinite(modes)):
                raise DesignRejected(f'design/modes is {modes.shape}, expected {r} finite rows')
        method = summary.get('method')
        if method not in IMC_METHODS and modes is None:
            raise DesignRejected(f"design method '{method}' needs design/modes")
        if method not in IMC_METHODS:
            try:
                SisoBank.from_rows(modes, 1.0)
            except ValueError as err:
                raise DesignRejected(f'design/modes: {err}') from err
        check_summary(summary)
        return cls(u=u, v=v, sigma=sigma, modes=modes, summary=dict(summary))

    def stated_delays(self, key: str) -> Optional[List[float]]:
        """Return the design's delays ``key`` of :data:`DELAY_KEYS` (None: not stated)."""
        details = self.summary.get('details')
        value = self.summary.get(key, details.get(key) if isinstance(details, dict) else None)
        return None if value is None else [float(k) for k in value]

    def controlled(self, epsilon: float) -> np.ndarray:
        """Return the mask sigma_i > epsilon (never a numerically zero singular value)."""
        return controlled_modes(self.sigma, epsilon, (self.u.shape[0], self.v.shape[0]))

    def mode_bank(self, lambda_s: float, epsilon: float, form: str, model: CdModel,
                  sample_time_s: float) -> SisoBank:
        """
        Return the r discrete mode controllers for a tuning (eq. 29-31, 25).

        IMC designs are rebuilt from lambda, epsilon and the form, so both retune live, for
        p_0(s) of the model's dead-time compensation at T (:mod:`cd_core.compensation`; the
        model's p(s) when its pairs share it). Other designs run their own mode controllers;
        epsilon may only switch modes off there.
        """
        controlled = self.controlled(epsilon)
        if self.method in IMC_METHODS:
            if form not in IMC_FORMS:
                raise DesignRejected(f"controller_form '{form}' is not one of {IMC_FORMS}")
            try:
                p0 = dynamics_compensation(model, sample_time_s)
            except ModelError as err:
                raise DesignRejected(str(err)) from err
            params = imc_parameters(form, lambda_s, p0.theta_s, p0.tau_s)
            return imc_mode_bank(params, self.sigma, controlled, sample_time_s)
        bank = SisoBank.from_rows(self.modes, sample_time_s)
        designed = np.any(self.modes != 0.0, axis=1)
        if np.any(controlled & ~designed):
            raise DesignRejected(f'epsilon {epsilon} switches on modes the {self.method} '
                                 'design has no controller for')
        rows = np.where(controlled[:, None], self.modes, 0.0)
        return SisoBank.from_rows(rows, bank.sample_time_s)

    def sample_time_matches(self, sample_time_s: float) -> bool:
        """Return whether the design's sample time (if stated) equals the controller's."""
        stated = self.summary.get('sample_time_s')
        return stated is None or math.isclose(float(stated), sample_time_s, rel_tol=1e-9)
