"""
How the ``svd_controller`` node takes a design: receiving it, adopting its tuning, switching.

:class:`DesignTaking` is the design half of
:class:`cd_control.nodes.svd_controller.SvdControllerNode`
(a mixin: it works on the node's parameters, model and controller). A design comes from the
latched design topics (:class:`cd_control.nodes.design_receiver.DesignParts`) or from
``design_file``; it is checked against the model and the sample time, its weights replace the
robust-stability gate's, its lambda, epsilon and form are adopted if ``use_design_tuning``,
and the controller switches to it bumplessly. A design that cannot run changes nothing. A
multi-beam model without ``design_file`` starts on its own design
(:func:`cd_design.stacked.model_design`, the scaled stacked SVD: mu-optimal lambda, or the
node's lambda when ``use_design_tuning`` is false) and still follows the design topics.
"""

from typing import Any, Dict, Optional
import warnings

from cd_control.nodes.design_receiver import checked_summary, read_design_file
from cd_control.nodes.svd_controller_params import PARAMETERS, TUNING
from cd_control.svd.controller import SvdController
from cd_control.svd.design_input import ControllerDesign, DELAY_KEYS, DesignRejected
from cd_control.svd.off_control import off_mask
from cd_core.model import ModelError
from cd_core.ros import codec
from cd_core.ros.params import get_values
from cd_core.weights import Weights
from cd_design.design import robust_stability_mu_peak
from cd_design.stacked import model_design
import numpy as np
from rclpy.parameter import Parameter

__all__ = ['DesignTaking']


class DesignTaking:
    """The design handling of the svd_controller node (mixed into the node class)."""

    _values: Dict[str, Any]

    @staticmethod
    def _weights_of(design: Optional[ControllerDesign]) -> Weights:
        """Return the weights of a design; the paper's when there is no design (yet)."""
        if design is not None and isinstance(design.summary.get('weights'), dict):
            return Weights.from_dict(design.summary['weights'])
        return Weights()

    @property
    def estimator_alpha(self) -> float:
        """Return the MD/CD estimator alpha of the design's loop (1: the full profile)."""
        sampled = self.design.summary.get('sampled') if self.design is not None else None
        return float((sampled or {}).get('estimator_alpha') or 1.0)

    def rs_mu(self, lambda_s: float, form: str) -> float:
        """Return the sampled loop's robust-stability mu peak (eq. 35) of the IMC loop."""
        weights, alpha = self.weights, self.estimator_alpha
        key = (lambda_s, form, id(weights), alpha)
        p0 = self.compensation.dynamics  # p_0(s): the loop the controller closes
        if self._rs_cache[0] != key:
            self._rs_cache = (key, robust_stability_mu_peak(
                lambda_s, p0.theta_s, p0.tau_s, weights, form,
                sample_time_s=self._values['sample_time'], estimator_alpha=alpha))
        return self._rs_cache[1]

    def _adopt_tuning(self, summary: Dict[str, Any]) -> None:
        """Set epsilon (and, for IMC designs, lambda and the form) to the design's values."""
        wanted = {'epsilon': summary.get('epsilon')}
        if summary.get('lambda_s') is not None:  # IMC designs; full-order ones have no lambda
            wanted['lambda'] = summary['lambda_s']
            wanted['controller_form'] = summary.get('form')
        current = get_values(self, PARAMETERS)
        updates = [Parameter(name, value=float(v) if name != 'controller_form' else v)
                   for name, v in wanted.items()
                   if v is not None and (name != 'controller_form' or v in ('pi', 'pid'))
                   and v != current[name]]  # unchanged values make no parameter event
        self.controller = None  # the post-set step must not retune the old design
        for result in self.set_parameters(updates):
            if not result.successful:
                self.get_logger().warning(f'kept own tuning: {result.reason}')
        self._values = get_values(self, PARAMETERS)

    def _startup_design(self) -> ControllerDesign:
        """Return the model's own design (a multi-beam model without design_file)."""
        v = self._values
        params = {'sample_time': v['sample_time'], 'epsilon': v['epsilon'],
                  'method': f"imc_{v['controller_form']}"}
        if not v['use_design_tuning']:
            params['lambda'] = v['lambda']
        try:
            with warnings.catch_warnings(record=True) as caught:  # to the node's log instead
                warnings.simplefilter('always')
                design = model_design(self.model, params)
        except (ModelError, ValueError) as err:
            raise DesignRejected(f"start-up design of model '{self.model.name}': {err}") from err
        for warning in caught:
            self.get_logger().warning(f'start-up design: {warning.message}')
        return ControllerDesign.from_design(design, self.model)

    # -- design -----------------------------------------------------------------------------

    @property
    def _received(self) -> Dict[str, Any]:
        """Return the design parts received so far (by topic key)."""
        return self._design_parts.parts

    @_received.setter
    def _received(self, parts: Dict[str, Any]) -> None:
        self._design_parts.parts = parts

    def _load_file(self, path: str) -> ControllerDesign:
        return read_design_file(path, lambda design: self._validated(
            ControllerDesign.from_design(design, self.model)))

    def _validated(self, design: ControllerDesign) -> ControllerDesign:
        if not design.sample_time_matches(self._values['sample_time']):
            raise DesignRejected(f"design sample time {design.summary.get('sample_time_s')} s "
                                 f"differs from the controller's {self._values['sample_time']} s")
        summary = design.summary
        reason = self.compensation.refusal(*(design.stated_delays(k) for k in DELAY_KEYS),
                                           summary.get('theta_s'), summary.get('tau_s'))
        if reason is not None:
            raise DesignRejected(reason)
        return design

    def _on_design_part(self, key: str, msg: Any) -> None:
        """Keep one design topic; take the design once all parts agree."""
        if self._values['design_file']:
            return
        rows = {'U': self.model.n_lanes, 'V': self.model.n_actuators}  # modes: any
        try:
            if not self._design_parts.offer(key, msg, checked_summary, rows):
                return
        except (DesignRejected, codec.CodecError) as err:
            self._designs.reject(str(err))
            return
        u, v, sigma, summary = self._design_parts.arrays()
        if (u.ndim != 2 or v.ndim != 2 or u.shape[1] != sigma.size
                or summary.get('n_modes', sigma.size) != sigma.size):
            return  # parts of two designs in flight: wait for the rest
        if self.design is not None and summary.get('design_hash') == self.design.design_hash:
            return
        try:
            self._take_design(self._validated(ControllerDesign.from_arrays(
                u, v, sigma, self._received.get('modes'), summary, self.model)))
        except DesignRejected as err:
            self._designs.reject(str(err))

    def _take_design(self, design: ControllerDesign) -> None:
        """
        Switch to a validated design, bumplessly, adopting its tuning if asked.

        Raises
        ------
        DesignRejected
            When no mode controllers can be built for it; the previous design, controller
            and tuning then stay as they were.

        """
        old = (self.design, self.weights, self.controller,
               {k: self._values[k] for k in sorted(TUNING)})
        previous = self.controller.setpoints if self.controller is not None else None
        old_running = self.running_design
        self.weights = self._weights_of(design)
        self.design = design
        summary = design.summary
        try:
            if self._values['use_design_tuning']:
                self._adopt_tuning(summary)
            zones = self._values['actuators_off_control']
            running = self.running_design = self._reduced(design, zones)
            controller = SvdController(
                running.u, running.v, self._bank(), running.controlled(self._values['epsilon']),
                self._limits_of(self._values),
                max_missing_fraction=self._values['max_missing_fraction'],
                product_dtype=self._values['product_precision'],
                interaction=self.scaling.gain, sigma=running.sigma,
                constraint_handling=self._values['constraint_handling'])
            controller.held = off_mask(zones, self.model.n_actuators)
            if self.scaling.target is not None:
                controller.set_target(self.scaling.target)
        except (DesignRejected, ValueError) as err:
            self._restore(*old)
            self.running_design = old_running
            raise DesignRejected(f'design {design.design_hash[:12]} cannot run: {err}') from err
        self.controller = controller
        self.state = 'design received'
        n_on = int(np.count_nonzero(self.controller.controlled))
        self.get_logger().info(f'design {design.design_hash[:12]} ({design.method}, '
                               f'{n_on} modes)')
        self._anchor(previous if previous is not None else self._positions,
                     refill=previous is None)  # the commands in flight still go out
        self._try_control()

    def _restore(self, design: Optional[ControllerDesign], weights: Weights,
                 controller: Optional[SvdController], tuning: Dict[str, Any]) -> None:
        """Go back to a previous design, its controller and its tuning."""
        self.design, self.weights, self.controller = design, weights, None
        changed = [Parameter(k, value=v) for k, v in tuning.items() if self._values[k] != v]
        if changed:
            self.set_parameters(changed)
        self._values = get_values(self, PARAMETERS)
        self.controller = controller
