"""
The ``cd_monitor`` node: CD performance figures of a running machine on ROS 2 topics.

A thin wrapper around :class:`cd_control.monitor.performance.PerformanceMonitor` (the figures are
defined in :mod:`cd_control.monitor.figures`). Subscribes ``profile``, ``actuator_positions`` and
the
latched design topics ``design/U``, ``design/V``, ``design/sigma``, ``design/summary`` (or
reads ``design_file``). Publishes, after each profile (std_msgs/Float64 unless said):
``monitor/scan_2sigma``, ``monitor/cd_2sigma``, ``monitor/md_variance``,
``monitor/cd_variance``, ``monitor/residual_variance``, ``monitor/controllable_power``,
``monitor/uncontrollable_power``, ``monitor/cusum``, ``monitor/cusum_alarm``
(std_msgs/Bool), ``monitor/spectrum`` (std_msgs/String JSON: cycles_per_lane, power,
cutoff) and ``monitor/status`` (JSON: every figure, the per-mode gain ratios, the state);
after each positions message ``monitor/picketing_index`` and ``monitor/model_mismatch``.
``~/reset_baseline`` (std_srvs/Trigger) restarts the CUSUM baseline. A profile with a NaN or
Inf value leaves the figures as they were; it is counted (``skipped_profiles`` and
``rejected_profiles`` of the status) and warned about, throttled.
"""

import argparse
import json
import math
import sys
from typing import Any, Dict, List, Optional

from cd_control.monitor.figures import Cusum
from cd_control.monitor.performance import MonitorDesign, PerformanceMonitor
from cd_core.health import monitor_health
from cd_core.ros import codec
from cd_core.ros.diagnostics import NodeDiagnostics
from cd_core.ros.main import run_node
from cd_core.ros.params import (declare_specs, describe_specs, ParameterSpecError, ParamSpec,
                                RejectionCounter)
from cd_core.ros.qos import DATA_QOS
import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool, Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

__all__ = ['FLOAT_TOPICS', 'MonitorNode', 'PARAMETERS', 'main']

NODE_NAME = 'cd_monitor'
#: Inputs: reliable with a deep queue, so a monitor slower than a lockstep loop drops no scan.
INPUT_QOS = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
#: Float64 topics under ``monitor/`` and the figure each carries.
FLOAT_TOPICS = {'scan_2sigma': 'scan_2sigma', 'cd_2sigma': 'cd_2sigma',
                'md_variance': 'md_variance', 'cd_variance': 'cd_variance',
                'residual_variance': 'residual_variance',
                'controllable_power': 'controllable_power',
                'uncontrollable_power': 'uncontrollable_power', 'cusum': 'cusum',
                'picketing_index': 'picketing_index', 'model_mismatch': 'mismatch'}
_AFTER_POSITIONS = ('picketing_index', 'model_mismatch')

PARAMETERS = (
    ParamSpec('window', 30, 'Scans in the MD/CD/residual and model-mismatch windows',
              'scans', minimum=2, maximum=100000, read_only=True),
    ParamSpec('baseline_samples', 30, 'Scans that set the CUSUM baseline of the 2-sigma',
              'scans', minimum=2, maximum=100000, read_only=True),
    ParamSpec('cusum_k', 0.5, 'CUSUM allowance, in baseline standard deviations', 'sigma',
              minimum=0.0, maximum=100.0, read_only=True),
    ParamSpec('cusum_h', 5.0, 'CUSUM alarm threshold, in baseline standard deviations',
              'sigma', minimum=0.0, maximum=1000.0, exclusive_minimum=True, read_only=True),
    ParamSpec('design_file', '', 'design.npz or its folder; empty = the latched design topics',
              read_only=True),
)


class MonitorNode(Node):
    """The performance monitor node (name ``cd_monitor``); ``**kwargs`` go to Node."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        # The design intake loads scipy (through the design types): with the node, not --help.
        from cd_control.nodes.design_receiver import DesignParts
        values = declare_specs(self, PARAMETERS)
        self.monitor = PerformanceMonitor(values['window'], Cusum(
            values['baseline_samples'], values['cusum_k'], values['cusum_h']))
        self._rejections = RejectionCounter(self.get_logger(), 'monitor input')
        self._pubs = {name: self.create_publisher(Float64, f'monitor/{name}', DATA_QOS)
                      for name in FLOAT_TOPICS}
        self._pub_alarm = self.create_publisher(Bool, 'monitor/cusum_alarm', DATA_QOS)
        self._pub_spectrum = self.create_publisher(String, 'monitor/spectrum', DATA_QOS)
        self._pub_status = self.create_publisher(String, 'monitor/status', DATA_QOS)
        self.create_subscription(Float64MultiArray, 'profile', self._on_profile, INPUT_QOS)
        self.create_subscription(Float64MultiArray, 'actuator_positions', self._on_positions,
                                 INPUT_QOS)
        self._design_parts = DesignParts(self, self._on_design,
                                         follow=not values['design_file'])
        self.create_service(Trigger, '~/reset_baseline', self._on_reset_baseline)
        if values['design_file']:
            self._load_file(values['design_file'])
        self.diagnostics = NodeDiagnostics(self, 'performance', self.status, monitor_health)

    def _load_file(self, path: str) -> None:
        from cd_control.nodes.design_receiver import read_design_file
        from cd_control.svd.design_input import DesignRejected
        try:
            design = read_design_file(path)
            self.monitor.set_design(MonitorDesign(design.u, design.v, design.sigma,
                                                  design.summary().to_dict()))
        except DesignRejected as err:
            raise ParameterSpecError(str(err)) from err
        except ValueError as err:
            raise ParameterSpecError(f'design_file {path}: {err}') from err

    def _on_design(self, key: str, msg: Any) -> None:
        """Keep one design part; take the design once U, V, sigma and summary agree."""
        from cd_control.nodes.design_receiver import json_summary
        try:
            if not self._design_parts.offer(key, msg, json_summary):
                return
        except (ValueError, codec.CodecError) as err:
            self._rejections.reject(str(err))
            return
        parts = self._design_parts.parts
        current = self.monitor.design
        if current is not None and current.design_hash == parts['summary'].get('design_hash'):
            return
        try:
            self.monitor.set_design(MonitorDesign(parts['U'], parts['V'], parts['sigma'],
                                                  parts['summary']))
        except ValueError:
            return  # parts of two designs in flight: wait for the rest
        design = self.monitor.design
        self.get_logger().info(f'design {design.design_hash[:12]}: cut-off '
                               f'{design.cutoff:.4g} cycles/lane')

    def _on_profile(self, msg: Float64MultiArray) -> None:
        try:
            profile = codec.from_msg(msg, what='profile')
        except codec.CodecError as err:
            self._rejections.reject(str(err))
            return
        skipped = self.monitor.skipped_profiles
        figures = self.monitor.on_profile(profile)
        if self.monitor.skipped_profiles > skipped:
            bad = int(np.count_nonzero(~np.isfinite(profile)))
            self._rejections.reject(f'profile: {bad} of {profile.size} values NaN/Inf: the '
                                    'figures are not updated')
        for name, key in FLOAT_TOPICS.items():
            if name not in _AFTER_POSITIONS and key in figures:
                self._pubs[name].publish(Float64(data=float(figures[key])))
        self._pub_alarm.publish(Bool(data=bool(figures.get('cusum_alarm', False))))
        self._pub_spectrum.publish(String(data=json.dumps(self.monitor.spectrum())))
        self._pub_status.publish(String(data=json.dumps(self.status())))

    def _on_positions(self, msg: Float64MultiArray) -> None:
        try:
            positions = codec.finite_or_raise(codec.from_msg(msg, what='actuator_positions'),
                                              'actuator_positions')
        except codec.CodecError as err:
            self._rejections.reject(str(err))
            return
        figures = self.monitor.on_positions(positions)
        for name in _AFTER_POSITIONS:
            if FLOAT_TOPICS[name] in figures:
                self._pubs[name].publish(Float64(data=float(figures[FLOAT_TOPICS[name]])))

    def _on_reset_baseline(self, request: Trigger.Request, response: Trigger.Response
                           ) -> Trigger.Response:
        self.monitor.cusum.reset()
        response.success = True
        response.message = (f'CUSUM baseline restarts: the next '
                            f'{self.monitor.cusum.baseline_samples} scans set it')
        return response

    def status(self) -> Dict[str, Any]:
        """Return what ``monitor/status`` publishes (NaN as null)."""
        monitor = self.monitor
        state = 'monitoring' if monitor.design is not None else 'no design yet'
        if monitor.profiles == 0:
            state = 'no profile yet'
        figures = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                   for k, v in monitor.figures.items() if k != 'gain_ratio'}
        ratios = [None if not math.isfinite(g) else g for g in monitor.figures.get(
            'gain_ratio', [])]
        return {'state': state, 'profiles': monitor.profiles,
                'skipped_profiles': monitor.skipped_profiles,
                'rejected_profiles': self._rejections.count, **figures, 'gain_ratio': ratios,
                'design_hash': None if monitor.design is None else monitor.design.design_hash}


def _parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The CD performance monitor node (cd_monitor). Parameters (--ros-args -p '
                    'name:=value or --params-file):\n' + describe_specs(PARAMETERS))


def main(args: Optional[List[str]] = None) -> int:
    """Run the cd_monitor node until SIGINT or SIGTERM; 2 for bad parameters or files."""
    return run_node(NODE_NAME, _parser(), lambda options: MonitorNode(),
                    (ParameterSpecError,), args)


if __name__ == '__main__':
    sys.exit(main())
