"""
The ``design`` executable: node ``design``, and ``design --offline PARAMS.yaml --out DIR``.

The node computes the robust SVD design of its model (:func:`cd_design.stacked.model_design`:
the paper's design of a single-beam model, the scaled stacked SVD of a model of several beams or
measurements) from its parameters on start and publishes it on latched topics (reliable,
transient-local, keep last 1, so a controller started later still gets it): ``design/U``
(m x r), ``design/V`` (n x r), ``design/sigma`` (r), ``design/modes`` (r x (q+1)^2: each mode's
discrete controller, see :meth:`SisoBank.to_rows`), ``design/summary`` (std_msgs/String JSON,
with the mu curve; for a stacked design also ``stacked``: the beams, the measurements, the
scalings w_u, w_y, so that U and V are those of G_s = W_y G W_u^-1, and ``compensation``: the
p_0(s) the design is for, the whole-sample delays per beam and measurement that make every pair
p_0(s) and the dead time they add to each pair, :func:`cd_design.stacked.compensation_summary`;
the node logs the same at INFO when there are delays). When no such delays give the pairs one
p_0(s) (time constants that differ, dead times that are not a measurement part plus a beam part,
a delay that is not a whole number of samples of ``sample_time``) there is no per-mode robust
design: the node then publishes the scaled stacked SVD only (U, V, sigma; no modes) with a
summary saying so (``robust_design`` false, ``reason`` naming the pairs), warns, and its
/diagnostics entry is an error; a parameter set asking for a design is refused with that reason.
``~/redesign`` (std_srvs/Trigger) recomputes and republishes; a change of ``method``,
``lambda``, ``epsilon``, ``tau_p`` or a weight is validated by computing the new design, which is
then published in one step (a refused set changes nothing).

Offline: ``design --offline config/paper_machine.yaml --out DIR [-p name:=value ...]`` reads the
``design`` section of a ROS params file, applies the overrides, and writes ``design.npz`` and
``design.yaml`` without starting ROS (a stacked design's scalings and delays are in design.npz as
``extra_input_scale``, ``extra_output_scale``, ``extra_beam_delay_samples`` and
``extra_measurement_delay_samples``; the command prints the compensation line); for
``full_block`` also ``mu_against_epsilon.png``. A model the delays cannot compensate is refused
with the reason (exit status 2), and nothing is written.

``lambda`` is used by the IMC methods only; ``dk_full_order`` and ``full_block`` ignore it (the
summary says so in ``lambda_note``). ``tau_p`` 0 means the method's default: 300 s, 480 s for
``full_block`` (seed section 5.4). ``dk_full_order`` takes a few seconds, ``full_block`` about
ten; a parameter set that asks for one blocks the node for that long.
"""

import argparse
import json
from pathlib import Path
import sys
from typing import Any, Callable, Dict, FrozenSet, List, Optional

from cd_core.health import design_health
from cd_core.model import CdModel, load_model, ModelError
from cd_core.ros import codec
from cd_core.ros.diagnostics import NodeDiagnostics
from cd_core.ros.main import run_node, split_ros_args
from cd_core.ros.params import (check_value, declare_specs, describe_specs, log_retune,
                                ParameterSpecError, register_callbacks)
from cd_core.ros.qos import LATCHED_QOS
from cd_design.design import Design
from cd_design.design_files import save_design
from cd_design.params import DESIGN_PARAMETERS
from cd_design.stacked import compensation_summary, model_design, stacked_problem
import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
import yaml

__all__ = ['PARAMETERS', 'DesignNode', 'design_params', 'main', 'offline']

NODE_NAME = 'design'
#: Written beside the design files by ``design --offline`` for a full_block design.
SWEEP_PNG = 'mu_against_epsilon.png'


#: The node's parameters: the rows of :data:`cd_design.params.DESIGN_PARAMETERS`.
PARAMETERS = DESIGN_PARAMETERS
#: The parameters that shape the design (a change of one redesigns).
DESIGN_KEYS = frozenset(s.name for s in PARAMETERS) - {'model'}


def design_params(values: Dict[str, Any]) -> Dict[str, Any]:
    """Return the :func:`compute_design` parameters of a set of node parameter values."""
    return {k: v for k, v in values.items() if k != 'model'}


def summary_message(design: Design, model: Optional[CdModel] = None) -> String:
    """
    Return design/summary: the summary JSON with the mu curves (the paper's Fig. 5).

    For a stacked design of ``model`` also ``stacked``: beams and measurements (name and size,
    in stacking order), the scalings ``input_scale`` (n) and ``output_scale`` (m) and
    ``compensation`` (:func:`cd_design.stacked.compensation_summary`).
    """
    summary = design.summary().to_dict()
    summary['mu_curve'] = {'omega_rad_s': design.omega_rad_s.tolist(),
                           'mu': design.mu.tolist(), 'mu_rs': design.mu_rs.tolist()}
    summary['sigma'] = design.sigma.tolist()
    if 'input_scale' in design.extras and model is not None:
        summary['stacked'] = stacking(model, design.extras['input_scale'],
                                      design.extras['output_scale'])
        summary['stacked']['compensation'] = compensation_summary(model, design.sample_time_s)
    return String(data=json.dumps(summary))


def stacking(model: CdModel, input_scale: np.ndarray, output_scale: np.ndarray
             ) -> Dict[str, Any]:
    """Return the summary's ``stacked``: beams, measurements (in stacking order), scalings."""
    return {'beams': [{'name': b.name, 'n_zones': b.n_zones} for b in model.beams],
            'measurements': [{'name': m.name, 'n_bins': m.n_bins} for m in model.measurements],
            'input_scale': input_scale.tolist(), 'output_scale': output_scale.tolist()}


class DesignNode(Node):
    """The design node (name ``design``); ``**kwargs`` go to Node."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._values = declare_specs(self, PARAMETERS)
        self.model: CdModel = load_model(self._values['model'])
        #: Why there is no robust design ('' when there is one): pairs with differing p(s).
        self.svd_only = ''
        self.design: Optional[Design] = None
        try:
            self.design = model_design(self.model, design_params(self._values))
        except ModelError as err:  # only a stacked model whose pairs no delays equalise
            self.svd_only = str(err)
        self._pending: Optional[Design] = None
        self.published = 0
        self._pubs = {name: self.create_publisher(Float64MultiArray, f'design/{name}',
                                                  LATCHED_QOS)
                      for name in ('U', 'V', 'sigma', 'modes')}
        self._pub_summary = self.create_publisher(String, 'design/summary', LATCHED_QOS)
        self.create_service(Trigger, '~/redesign', self._on_redesign)
        register_callbacks(self, PARAMETERS, self._apply, self._check)
        self.diagnostics = NodeDiagnostics(
            self, 'design',
            lambda: {**({} if self.design is None else self.design.summary().to_dict()),
                     'published': self.published},
            design_health, hardware_id=self.model.name)
        self.publish()

    def _check(self, values: Dict[str, Any]) -> Optional[str]:
        """Compute the design a parameter set asks for; return why it fails, or None."""
        self._pending = None
        try:
            self._pending = model_design(self.model, design_params(values))
        except ValueError as err:
            return str(err)
        return None

    def _apply(self, values: Dict[str, Any], changed: FrozenSet[str]) -> None:
        old, self._values = self._values, values
        log_retune(self.get_logger(), old, values, changed)
        if changed & DESIGN_KEYS and self._pending is not None:
            self.design, self._pending = self._pending, None
            self.publish()

    def publish(self) -> None:
        """Publish the current design on the latched topics (or the stacked SVD only)."""
        design = self.design
        if design is None:
            self._publish_svd_only()
            return
        self._pubs['U'].publish(codec.to_msg(design.u))
        self._pubs['V'].publish(codec.to_msg(design.v))
        self._pubs['sigma'].publish(codec.to_msg(design.sigma, ('mode',)))
        self._pubs['modes'].publish(codec.to_msg(design.modes.to_rows(),
                                                 ('mode', 'coefficient')))
        self._pub_summary.publish(summary_message(design, self.model))
        self.published += 1
        self.get_logger().info(
            f'published design {design.design_hash[:12]}: {design.method}, '
            f'{_lambda_text(design)}, epsilon {design.epsilon:g}, {design.n_controlled} modes, '
            f'mu {design.mu_peak:.3f}')
        if 'beam_delay_samples' in design.extras:
            self.get_logger().info(compensation_summary(self.model,
                                                        design.sample_time_s)['note'])

    def _publish_svd_only(self) -> None:
        """Publish U, V, sigma of the scaled stacked plant and a summary saying why no more."""
        problem = stacked_problem(self.model)
        svd = problem.svd
        self._pubs['U'].publish(codec.to_msg(svd.u))
        self._pubs['V'].publish(codec.to_msg(svd.v))
        self._pubs['sigma'].publish(codec.to_msg(svd.sigma, ('mode',)))
        summary = {'model_name': self.model.name, 'model_fingerprint': self.model.fingerprint(),
                   'robust_design': False, 'reason': self.svd_only,
                   'sigma': svd.sigma.tolist(),
                   'stacked': stacking(self.model, problem.input_scale, problem.output_scale)}
        self._pub_summary.publish(String(data=json.dumps(summary)))
        self.published += 1
        self.get_logger().warning(f'published the scaled stacked SVD only ({svd.sigma.size} '
                                  f'modes), no robust design: {self.svd_only}')

    def _on_redesign(self, request: Trigger.Request, response: Trigger.Response
                     ) -> Trigger.Response:
        try:
            self.design = model_design(self.model, design_params(self._values))
        except ValueError as err:
            response.success, response.message = False, str(err)
            return response
        self.publish()
        response.success = True
        response.message = (f'design {self.design.design_hash[:12]} published, mu '
                            f'{self.design.mu_peak:.4f}')
        return response


def _parse_override(text: str) -> tuple:
    name, sep, value = text.partition(':=')
    if not sep or not name:
        raise ValueError(f"override '{text}' is not name:=value")
    return name, yaml.safe_load(value)


def read_params_file(path: str) -> Dict[str, Any]:
    """Return the ``design`` section of a ROS params file (any ``*/design`` key)."""
    try:
        content = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ValueError(f'cannot read params file {path}: {err}') from err
    if not isinstance(content, dict):
        raise ValueError(f'params file {path} does not hold a mapping')
    for key, section in content.items():
        if str(key).split('/')[-1] == NODE_NAME and isinstance(section, dict):
            return dict(section.get('ros__parameters', {}) or {})
    return {}


def offline(params_file: Optional[str], out_dir: str, overrides: List[str],
            report: Callable[[str], None] = lambda text: None) -> Design:
    """
    Compute the design of a params file (plus overrides) and write design.npz/design.yaml.

    ``report`` gets the compensation line of a stacked design whose pairs need delays.

    Raises
    ------
    ValueError, ModelError
        On a bad file, override, parameter or model (one-line reasons).

    """
    values = {s.name: s.default for s in PARAMETERS}
    if params_file:
        given = read_params_file(params_file)
        unknown = sorted(set(given) - set(values) - {'use_sim_time'})
        if unknown:
            raise ValueError(f'unknown design parameter(s) {unknown} in {params_file}')
        values.update({k: v for k, v in given.items() if k in values})
    for text in overrides:
        name, value = _parse_override(text)
        if name not in values:
            raise ValueError(f'unknown design parameter {name!r}')
        values[name] = value
    for spec in PARAMETERS:
        value = values[spec.name]
        if isinstance(spec.default, float) and type(value) is int:
            values[spec.name] = float(value)  # offline, YAML's 300 means 300.0
    reasons = [r for r in (check_value(s, values[s.name]) for s in PARAMETERS) if r]
    if reasons:
        raise ValueError('; '.join(reasons))
    model = load_model(values['model'])
    design = model_design(model, design_params(values))
    save_design(design, out_dir)
    if 'beam_delay_samples' in design.extras:
        report(compensation_summary(model, design.sample_time_s)['note'])
    if design.method == 'full_block':
        # Loaded only here: the plot needs matplotlib, the sweep python-control.
        from cd_design.methods import epsilon_sweep_of
        from cd_design.plots import plot_mu_against_epsilon
        plot_mu_against_epsilon(epsilon_sweep_of(design), Path(out_dir) / SWEEP_PNG)
    return design


def _lambda_text(design: Design) -> str:
    """Return 'lambda 495.6 s (8.26 min)', or the method's own figures without a lambda."""
    if design.lambda_s == design.lambda_s:  # not NaN
        return f'lambda {design.lambda_s:.1f} s ({design.lambda_s / 60:.2f} min)'
    info = design.info
    if design.method == 'dk_full_order':
        return (f"order {info['bank_order']} ({info['design_model']}), mu per step "
                + ' '.join(f'{x:.4f}' for x in design.extras['mu_per_step']))
    return (f"d1 {info['d1']:.4g}, d2 {info['d2']:.4g}, lambda per mode "
            f"{info['lambda_min_s']:.0f}..{info['lambda_max_s']:.0f} s")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='design', formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The robust SVD design node (named design), or --offline to write the design '
                    'files. Parameters:\n' + describe_specs(PARAMETERS))
    parser.add_argument('--offline', metavar='PARAMS.yaml', nargs='?', const='',
                        help='compute without ROS from a params file (its design section)')
    parser.add_argument('--out', metavar='DIR', help='folder for design.npz and design.yaml')
    parser.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='override a parameter (offline)')
    return parser


def main(args: Optional[List[str]] = None) -> int:
    """Run the design node, or the offline design with --offline; 2 on bad input."""
    argv = list(sys.argv if args is None else args)
    if '--offline' in argv and '--ros-args' not in argv:
        own = argv[1:]  # rcl would take each -p name:=value for a (deprecated) remap rule
    else:
        argv, own = split_ros_args('design', args)
    options = _parser().parse_args(own)
    if options.offline is None:
        return run_node('design', _parser(), lambda opts: DesignNode(),
                        (ParameterSpecError, ModelError, ValueError), argv)
    if not options.out:
        print('design: --offline needs --out DIR', file=sys.stderr)
        return 2
    try:
        design = offline(options.offline or None, options.out, options.param, print)
    except (ValueError, ModelError, OSError) as err:
        print(f'design: {err}'.replace('\n', ' '), file=sys.stderr)
        return 2
    print(f'{design.method}: {_lambda_text(design)}, '
          f'epsilon {design.epsilon:g}, {design.n_controlled} of {design.sigma.size} modes, '
          f'mu {design.mu_peak:.4f}, robust-stability mu {design.mu_rs_peak:.4f}; '
          f'wrote {Path(options.out) / "design.npz"} and design.yaml')
    return 0


if __name__ == '__main__':
    sys.exit(main())
