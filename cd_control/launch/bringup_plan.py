"""
What ``bringup`` starts: the nodes, their ROS arguments and the command line that says so.

:class:`Plan` holds what to start (nodes, params file, namespace, plant mode and time scale,
recording, managed nodes, the monitor) and gives every node its ``--ros-args``; :func:`plan_of`
checks the parsed arguments into a Plan (ValueError with a one-line reason). No node is started
here (``cd_control.launch.bringup`` does that).
"""

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

from cd_control.launch.scenarios import find_config
from rclpy.validate_namespace import validate_namespace
import yaml

__all__ = ['MANAGED', 'NODE_PROGRAMS', 'NODES', 'OPTIONAL_TOPICS', 'Plan', 'plan_of',
           'RECORDED_TOPICS']

#: Node name -> (executable, module), in start order.
NODE_PROGRAMS = {'design': ('design', 'cd_design.node'),
                 'plant_sim': ('plant_sim', 'cd_plant_sim.node'),
                 'svd_controller': ('svd_controller', 'cd_control.nodes.svd_controller'),
                 'mpc_controller': ('mpc_controller', 'cd_control.nodes.mpc_controller'),
                 'recorder': ('record', 'cd_control.nodes.record'),
                 'cd_monitor': ('cd_monitor', 'cd_control.nodes.cd_monitor')}
NODES = ('design', 'plant_sim', 'svd_controller')
#: Managed with ``--managed``, in activation order (the first profile finds a controller).
MANAGED = ('svd_controller', 'plant_sim')
#: What ``--record`` records (relative names resolve in the namespace).
RECORDED_TOPICS = ('profile', 'actuator_setpoints', 'actuator_positions', 'disturbance',
                   'design/U', 'design/V', 'design/sigma', 'design/modes', 'design/summary',
                   'controller/status', 'profile_2sigma', 'plant_sim/status', '/parameter_events')
#: Recorded when published (perturbed plants only), never waited for.
OPTIONAL_TOPICS = ('plant_sim/true_gain',)


@dataclass
class Plan:
    """What to start and with which ROS arguments."""

    params_file: Path
    namespace: str = ''
    mode: Optional[str] = None
    time_scale: Optional[float] = None
    ros_args: List[str] = field(default_factory=list)
    node_params: Dict[str, List[str]] = field(default_factory=dict)
    record: Optional[Path] = None
    storage: str = 'mcap'
    managed: bool = False
    monitor: bool = False

    def nodes(self) -> List[str]:
        """Return the nodes to start (without the recorder)."""
        return list(NODES) + (['cd_monitor'] if self.monitor else [])

    def node_args(self, node: str) -> List[str]:
        """Return one node's ``--ros-args ...`` (the user's extra arguments last, so they win)."""
        args = ['--ros-args', '--params-file', str(self.params_file)]
        if self.namespace:
            args += ['-r', f'__ns:={self.namespace}']
        if node == 'plant_sim' and self.mode:
            args += ['-p', f'mode:={self.mode}']
        if node == 'plant_sim' and self.time_scale:
            args += ['-p', f'time_scale:={float(self.time_scale)!r}']
        return args + list(self.node_params.get(node, [])) + list(self.ros_args)


def plan_of(args: argparse.Namespace) -> Plan:
    """Return the Plan of parsed arguments; raise ValueError with a one-line reason."""
    if args.time_scale is not None and not 0 < args.time_scale < float('inf'):
        raise ValueError(f'--time-scale must be positive, got {args.time_scale}')
    if args.duration is not None and not 0 < args.duration < float('inf'):
        raise ValueError(f'--duration must be positive, got {args.duration}')
    if args.steps is not None and args.steps < 1:
        raise ValueError(f'--steps must be at least 1, got {args.steps}')
    namespace = args.namespace.strip()
    if namespace:
        namespace = '/' + namespace.strip('/')
        try:
            validate_namespace(namespace)
        except Exception as err:  # noqa: B902 - InvalidNamespaceException and friends
            raise ValueError(f'bad --namespace {args.namespace!r}: '
                             + str(err).splitlines()[0]) from err
    params_file = args.params_file or find_config('paper_machine.yaml')
    try:
        content = yaml.safe_load(Path(params_file).read_text(encoding='utf8'))
    except (OSError, yaml.YAMLError) as err:
        raise ValueError(f'cannot read params file {params_file}: {err}'.replace('\n', ' '))
    if not isinstance(content, dict):
        raise ValueError(f'params file {params_file} does not hold a mapping')
    if args.record is not None and args.record.exists():
        raise ValueError(f'{args.record} exists already; give a new bag folder')
    return Plan(Path(params_file).resolve(), namespace, args.mode, args.time_scale, args.ros_args,
                record=args.record, storage=args.storage, managed=args.managed,
                monitor=args.monitor)
