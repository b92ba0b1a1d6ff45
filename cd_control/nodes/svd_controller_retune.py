"""
How the ``svd_controller`` node retunes: the on-set check and the one-step apply.

:class:`Retuning` is the parameter half of
:class:`cd_control.nodes.svd_controller.SvdControllerNode` (a mixin: it works on the node's
parameters, model, design and controller). A parameter set is checked whole before it is
accepted (limits, clean-up, the sampled-loop robust-stability gate of eq. 35 on lambda, the
mode controllers of the new tuning, the zones off control) and refused with a reason that
names the limit it hit; an accepted one is applied in one step, bumplessly, and logged at INFO
(``name: old -> new``, plain numbers).
"""

import math
from typing import Any, Dict, FrozenSet, Optional, Sequence

from cd_control.nodes.svd_controller_params import (cleanup_of, LIMITS, limits_of,
                                                    refused_for_beams, TUNING)
from cd_control.svd.design_input import ControllerDesign, DesignRejected, IMC_METHODS
from cd_control.svd.off_control import off_mask, reduced_design, StuckZoneDetector
from cd_core.anti_windup import anti_windup_gains
from cd_core.profile_cleanup import ProfileCleanup
from cd_core.ros.params import log_retune, plain_value
from cd_design.harmonic_tuning import exact_fastest_robust_lambda
from cd_design.sampled_tuning import sampled_fastest_robust_lambda, sampled_nominal_lambda_limit
import numpy as np

__all__ = ['Retuning']


class Retuning:
    """The parameter handling of the svd_controller node (mixed into the node class)."""

    _values: Dict[str, Any]

    def imc_running(self) -> bool:
        """Return whether lambda means anything: no design yet, or an IMC design."""
        return self.design is None or self.design.method in IMC_METHODS

    def lambda_refusal(self, values: Dict[str, Any]) -> Optional[str]:
        """Return why the sampled loop refuses ``values['lambda']`` (None if it takes it)."""
        if not self.imc_running() or values['allow_nonrobust']:
            return None
        lambda_s, form = values['lambda'], values['controller_form']
        mu = self.rs_mu(lambda_s, form)
        if mu < 1.0:
            return None
        p0, period = self.compensation.dynamics, values['sample_time']  # p_0(s), the loop's
        theta, tau = p0.theta_s, p0.tau_s
        loop = f'the sampled loop (T = {period:g} s, IMC-{form.upper()})'
        alpha = self.estimator_alpha
        try:
            if mu == math.inf:
                limit = sampled_nominal_lambda_limit(theta, tau, period, form,
                                                     estimator_alpha=alpha)
                return (f'lambda {lambda_s:g} s is below the nominal stability limit '
                        f'{limit:.1f} s of {loop}: not robustly stable either')
            # The gate's own bound (exact for LTI perturbations), searched up from the
            # constant-hold limit, which is not above it.
            start = sampled_fastest_robust_lambda(theta, tau, period, self.weights, form,
                                                  estimator_alpha=alpha)
            limit = exact_fastest_robust_lambda(theta, tau, period, self.weights, form,
                                                start_s=start, estimator_alpha=alpha)
        except ValueError as err:  # no lambda of the searched range is stable
            return f'lambda {lambda_s:g} s is not robustly stable on {loop}: {err}'
        return (f'lambda {lambda_s:g} s is not robustly stable on {loop}: below the '
                f'robust-stability limit {limit:.1f} s (mu = {mu:.3f} >= 1, eq. 35); set '
                'allow_nonrobust to force it')

    def _check(self, values: Dict[str, Any]) -> Optional[str]:
        """Return why a merged parameter set cannot run, or None."""
        if self.multi_beam:
            reason = refused_for_beams(values, self._values)
            if reason:
                return reason
        try:
            limits_of(values).validate()
            cleanup_of(values).validate(self.model.n_lanes)
        except ValueError as err:
            return str(err)
        reason = self.lambda_refusal(values)
        if reason is not None:
            return reason
        if values['design_file'] != self._values['design_file'] and values['design_file']:
            try:
                self._load_file(values['design_file'])
            except DesignRejected as err:
                return str(err)
        if self.design is None:
            try:
                off_mask(values['actuators_off_control'], self.model.n_actuators)
            except ValueError as err:
                return f'actuators_off_control: {err}'
            return None
        try:
            design = self._reduced(self.design, values['actuators_off_control'])
            bank = design.mode_bank(values['lambda'], values['epsilon'],
                                    values['controller_form'], self.model,
                                    values['sample_time'])
            anti_windup_gains(bank)  # an absurd lambda (1e-100 s, forced) has none
        except (DesignRejected, ValueError) as err:
            return str(err)
        controlled = design.controlled(values['epsilon'])
        if not np.any(controlled):
            return (f"epsilon {values['epsilon']:g} leaves no mode controlled (largest "
                    f'singular value {float(design.sigma[0]):.4g})')
        if self.controller is not None:  # the limits' projection of the new set forms
            return self.controller.check_constraint_handling(
                values['constraint_handling'], self._limits_of(values), design.v, bank,
                controlled, design.sigma)
        return None

    def _cleanup_of(self, values: Dict[str, Any]) -> Optional[ProfileCleanup]:
        """Return the checked profile clean-up of a parameter set, None when it does nothing."""
        cleanup = cleanup_of(values)
        cleanup.validate(self.model.n_lanes)
        return None if cleanup == ProfileCleanup(missing='mask', spike_window=0) else cleanup

    def _reduced(self, design: ControllerDesign, zones: Sequence[int]) -> ControllerDesign:
        """Return the design without the zones off control (ValueError, DesignRejected)."""
        try:
            off = off_mask(zones, self.model.n_actuators)
        except ValueError as err:
            raise ValueError(f'actuators_off_control: {err}') from err
        return reduced_design(design, off)

    def _apply(self, values: Dict[str, Any], changed: FrozenSet[str]) -> None:
        """Apply an accepted parameter set in one step; log each change at INFO."""
        old, self._values = self._values, values
        log_retune(self.get_logger(), old, values, changed)
        self._cleanup = self._cleanup_of(values)  # checked in _check
        self.arrivals.lead_s = values['prewarm_lead']
        if 'design_file' in changed and values['design_file']:
            self._design_parts.unfollow()
            try:
                self._take_design(self._load_file(values['design_file']))
            except DesignRejected as err:  # checked in _check: only if the file changed since
                self._designs.reject(str(err))
            return
        if 'design_file' in changed:
            self._design_parts.follow()  # back to the topics: their latched design comes again
        if {'stuck_tolerance', 'stuck_samples'} & changed:
            self.detector = StuckZoneDetector(self.model.n_actuators, values['stuck_tolerance'],
                                              values['stuck_samples'])
        if self.controller is None:
            return
        if changed & LIMITS:
            self.controller.limits = self._limits_of(values)
        if 'constraint_handling' in changed:
            self.controller.set_constraint_handling(values['constraint_handling'])
        if 'actuators_off_control' in changed:
            self._switch_off_control(values['actuators_off_control'])
        elif changed & TUNING:
            self.controller.set_modes(self._bank(),
                                      self.running_design.controlled(values['epsilon']))
            if self.controller.started:
                # Every mode re-anchors at the last setpoints: under an active limit the modes
                # switched off stop pushing, which would otherwise move the projection at once.
                self._anchor(self.controller.setpoints, refill=False)
        if 'enabled' in changed and values['enabled'] and not old['enabled']:
            self._anchor(self._positions)
        self.controller.max_missing_fraction = values['max_missing_fraction']

    def _bank(self) -> Any:
        v = self._values
        return self.running_design.mode_bank(v['lambda'], v['epsilon'], v['controller_form'],
                                             self.model, v['sample_time'])

    def _switch_off_control(self, zones: Sequence[int]) -> None:
        """Redesign without the off zones and switch bumplessly (checked in _check)."""
        self.running_design = self._reduced(self.design, zones)
        held = off_mask(zones, self.model.n_actuators)
        if self._positions is not None and self.controller.started:
            # An off zone holds at its last setpoint; one found stuck where it really is.
            stuck = held & self.detector.flagged
            self.controller.start(np.where(stuck, self._positions, self.controller.setpoints))
            # A stuck zone's commands in flight go where it is; the others' still go out.
            line = self.compensation.commands
            line.fill_where(stuck, self.controller.setpoints)
            self._recent.append(line.last)
            self._positions_explained = None
        self.controller.set_decoupling(self.running_design.u, self.running_design.v,
                                       self._bank(),
                                       self.running_design.controlled(self._values['epsilon']),
                                       held, sigma=self.running_design.sigma)
        self.detector.clear(np.flatnonzero(held))
        self.get_logger().info(f'zones off control: {plain_value(np.flatnonzero(held))}; '
                               f'{int(np.count_nonzero(self.controller.controlled))} modes')
