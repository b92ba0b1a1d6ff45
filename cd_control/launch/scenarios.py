"""
The demo's scenarios: what to run, for how long, and what to change on the way; no rclpy.

A scenario is a YAML file in ``config/scenarios/`` (shipped to ``share/cd_control/config/
scenarios``), named after the file::

    description: IMC-PI, epsilon = 0.12, the streak of Fig. 6 (the paper's Fig. 8)
    minutes: 60.0                 # simulated minutes
    parameters:                   # per node, on top of the params file (as -p name:=value)
      design: {epsilon: 0.12}
      plant_sim: {uncertainty: none}
    actions:                      # optional, in simulated time
      - at_min: 15.0
        node: svd_controller
        set: {lambda: 495.6}      # through the node's parameter service

Nodes are ``plant_sim``, ``design``, ``svd_controller`` and ``mpc_controller``; the key
``controller: mpc_controller`` runs the CD-MPC in place of the SVD controller. Values keep
their YAML types: write doubles with a decimal point (``600.0``), as in a ROS params file,
since a ROS double parameter refuses an integer; zone lists are lists of integers.
"""

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Tuple, Union

from cd_core.model import model_units
from cd_core.model_file import config_dirs
import yaml

__all__ = ['Action', 'CONTROLLERS', 'NODES', 'Scenario', 'ScenarioError', 'config_dirs',
           'find_config', 'list_scenarios', 'load_scenario', 'parse_scenario', 'ros_value',
           'scenario_dirs']

#: The nodes a scenario may configure, by node name.
NODES = ('plant_sim', 'design', 'svd_controller', 'mpc_controller')
#: The controllers a scenario may run (``controller:``; svd_controller by default).
CONTROLLERS = ('svd_controller', 'mpc_controller')
_KEYS = {'description', 'minutes', 'parameters', 'actions', 'controller'}
_ACTION_KEYS = {'at_min', 'node', 'set'}


class ScenarioError(ValueError):
    """A scenario that cannot be found or does not make sense; the message says which and why."""


@dataclass(frozen=True)
class Action:
    """A parameter change sent to one node once the simulated time reaches ``at_s``."""

    at_s: float
    node: str
    parameters: Dict[str, Any]


@dataclass(frozen=True)
class Scenario:
    """
    A named closed-loop run of the demo.

    Attributes
    ----------
    name : str
        The file name without ``.yaml``.
    description : str
        One line for people.
    minutes : float
        Simulated minutes to run.
    parameters : dict
        Node name -> {parameter: value}, applied at start-up.
    actions : tuple of Action
        Timed parameter changes, in order of time.
    path : pathlib.Path, optional
        Where it was read from.
    controller : str
        The controller node the demo runs: ``svd_controller`` or ``mpc_controller``.

    """

    name: str
    description: str
    minutes: float
    parameters: Dict[str, Dict[str, Any]] = field(default_factory=dict)
    actions: Tuple[Action, ...] = ()
    path: Optional[Path] = None
    controller: str = 'svd_controller'

    @property
    def model(self) -> str:
        """Return the name of the plant's model file (the paper machine unless plant_sim's)."""
        return str(self.parameters.get('plant_sim', {}).get('model', 'paper_machine'))

    def units(self) -> Tuple[str, str]:
        """Return (profile, actuator) units of the scenario's plant model (its model file's)."""
        return model_units(self.model)

    def node_args(self, node: str) -> List[str]:
        """Return the ``-p name:=value`` arguments of one node's start-up parameters."""
        args: List[str] = []
        for name, value in self.parameters.get(node, {}).items():
            args += ['-p', f'{name}:={ros_value(value)}']
        return args


def find_config(name: str) -> Path:
    """
    Return the first ``config/<name>`` found in :func:`config_dirs`.

    Raises
    ------
    ScenarioError
        When no folder has it (the message lists the folders).

    """
    for folder in config_dirs():
        if (folder / name).is_file():
            return folder / name
    raise ScenarioError(f"no config/{name} in {', '.join(str(d) for d in config_dirs())}")


def scenario_dirs() -> List[Path]:
    """Return the folders searched for scenarios, in order."""
    return [d / 'scenarios' for d in config_dirs()]


def list_scenarios() -> List[str]:
    """Return the names of the shipped scenarios, sorted."""
    return sorted({p.stem for d in scenario_dirs() if d.is_dir() for p in d.glob('*.yaml')})


def ros_value(value: Any) -> str:
    """Return a value as the YAML text of a ROS ``-p name:=value`` argument (same type back)."""
    integers = isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool)
                                               for v in value)  # an integer array (zone lists)
    if not (isinstance(value, (bool, int, float, str)) or integers):
        raise ScenarioError(f'cannot pass {value!r} as a ROS parameter value')
    # PyYAML quotes a string it would read back as something else ('1.5', 'yes', ' x').
    return yaml.safe_dump(value, default_flow_style=True, width=math.inf).removesuffix(
        '...\n').strip()


def _check_parameters(where: str, params: Any) -> Dict[str, Any]:
    if not isinstance(params, Mapping):
        raise ScenarioError(f'{where}: expected a mapping of parameter: value')
    for key, value in params.items():
        if not isinstance(key, str) or not key:
            raise ScenarioError(f'{where}: parameter name {key!r} is not a string')
        if isinstance(value, dict) or value is None:
            raise ScenarioError(f'{where}: {key} must be a bool, number, string or list of '
                                'integers')
        try:
            ros_value(value)
        except ScenarioError as err:
            raise ScenarioError(f'{where}: {key}: {err}') from err
    return dict(params)


def _node(where: str, node: Any) -> str:
    if node not in NODES:
        raise ScenarioError(f"{where}: unknown node {node!r} (one of {', '.join(NODES)})")
    return node


def parse_scenario(content: Any, name: str, path: Optional[Path] = None) -> Scenario:
    """
    Return the Scenario that the content of a scenario file describes.

    Raises
    ------
    ScenarioError
        For unknown keys or nodes, a non-positive duration, actions outside the run.

    """
    where = str(path) if path is not None else name
    if not isinstance(content, Mapping):
        raise ScenarioError(f'{where}: a scenario is a mapping with keys '
                            f"{', '.join(sorted(_KEYS))}")
    unknown = sorted(set(content) - _KEYS)
    if unknown:
        raise ScenarioError(f'{where}: unknown key(s) {unknown}')
    minutes = content.get('minutes', 60.0)
    if isinstance(minutes, bool) or not isinstance(minutes, (int, float)) \
            or not 0 < minutes < math.inf:
        raise ScenarioError(f'{where}: minutes must be a positive number, got {minutes!r}')
    parameters = {}
    for node, params in (content.get('parameters') or {}).items():
        parameters[_node(f'{where}: parameters', node)] = _check_parameters(
            f'{where}: parameters of {node}', params or {})
    actions = []
    for i, item in enumerate(content.get('actions') or []):
        at = f'{where}: action {i + 1}'
        if not isinstance(item, Mapping) or set(item) != _ACTION_KEYS:
            raise ScenarioError(f"{at}: needs exactly the keys {', '.join(sorted(_ACTION_KEYS))}")
        at_min = item['at_min']
        if isinstance(at_min, bool) or not isinstance(at_min, (int, float)) \
                or not 0 <= at_min < minutes:
            raise ScenarioError(f'{at}: at_min must be in [0, {minutes:g}), got {at_min!r}')
        params = _check_parameters(at, item['set'])
        if not params:
            raise ScenarioError(f'{at}: sets nothing')
        actions.append(Action(float(at_min) * 60.0, _node(at, item['node']), params))
    controller = content.get('controller', 'svd_controller')
    if controller not in CONTROLLERS:
        raise ScenarioError(f"{where}: controller must be one of {', '.join(CONTROLLERS)}, got "
                            f'{controller!r}')
    return Scenario(name, str(content.get('description', '')).strip(), float(minutes),
                    parameters, tuple(sorted(actions, key=lambda a: a.at_s)), path, controller)


def load_scenario(name_or_path: Union[str, Path]) -> Scenario:
    """
    Load a scenario by name (from :func:`scenario_dirs`) or from a YAML path.

    Raises
    ------
    ScenarioError
        When it is not found (the message lists the known names) or does not parse.

    """
    path = Path(name_or_path)
    if not path.is_file():
        found = [d / f'{name_or_path}.yaml' for d in scenario_dirs()
                 if (d / f'{name_or_path}.yaml').is_file()]
        if not found:
            raise ScenarioError(f"unknown scenario '{name_or_path}' (known: "
                                f"{', '.join(list_scenarios()) or 'none'})")
        path = found[0]
    try:
        content = yaml.safe_load(path.read_text(encoding='utf8'))
    except (OSError, yaml.YAMLError) as err:
        reason = str(err).replace('\n', ' ')
        raise ScenarioError(f'cannot read scenario {path}: {reason}') from err
    return parse_scenario(content, path.stem, path)
