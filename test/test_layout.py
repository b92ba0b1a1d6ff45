"""
The package layout (issue 10): cd_core <- cd_plant_sim and cd_core <- cd_design <- cd_control.

A mill runs the design and the controller without the simulator, so nothing a deployment runs may
import ``cd_plant_sim``; only the launchers that start the simulator may. Checked twice: on the
source (every ``import`` statement) and by importing each deployment module in a fresh interpreter
and listing what it loaded.
"""

import ast
from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: Modules allowed to import the simulator: they start it.
STARTS_SIMULATOR = {'cd_control/launch/bringup.py', 'cd_control/launch/demo.py',
                    'cd_control/launch/demo_loop.py', 'cd_control/launch/demo_identify.py',
                    'cd_control/launch/demo_beams.py'}
#: Which top-level packages each package may import from this project.
ALLOWED = {'cd_core': {'cd_core'},
           'cd_plant_sim': {'cd_core', 'cd_plant_sim'},
           'cd_design': {'cd_core', 'cd_design'},
           'cd_identify': {'cd_core', 'cd_identify'},
           'cd_control': {'cd_core', 'cd_design', 'cd_identify', 'cd_control'}}
#: What running one deployment module must never load (module prefixes).
DEPLOYMENT_MODULES = ['cd_control.nodes.svd_controller', 'cd_design.node',
                      'cd_control.nodes.record', 'cd_control.launch.analyze',
                      'cd_control.nodes.cd_monitor', 'cd_control.nodes.bump_test',
                      'cd_control.launch.identify']
HEAVY_FOR_CONTROLLER = {'cd_plant_sim', 'control', 'matplotlib', 'slycot'}


def project_imports(path: Path) -> set:
    """Return the project packages (cd_*) that the module at ``path`` imports."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        else:
            continue
        found.update(name.split('.')[0] for name in names if name.startswith('cd_'))
    return found


def test_imports_run_one_way():
    """Every module of every package imports only the packages below it."""
    wrong = []
    for package, allowed in ALLOWED.items():
        for path in sorted((ROOT / package).rglob('*.py')):
            relative = path.relative_to(ROOT).as_posix()
            extra = project_imports(path) - allowed
            if relative in STARTS_SIMULATOR:
                extra -= {'cd_plant_sim'}
            if extra:
                wrong.append(f'{relative} imports {sorted(extra)}')
    assert wrong == []


@pytest.fixture(name='loaded', scope='module')
def fixture_loaded() -> dict:
    """Return every module name each checked module loads, imported in fresh interpreters."""
    modules = sorted(set(DEPLOYMENT_MODULES) | {'cd_design.design'})
    procs = {module: subprocess.Popen(
        [sys.executable, '-c', f'import sys, {module}; print("\\n".join(sorted(sys.modules)))'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        for module in modules}  # all at once: each takes seconds of imports
    found = {}
    for module, proc in procs.items():
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
        found[module] = out.split()
    return found


@pytest.mark.parametrize('module', DEPLOYMENT_MODULES)
def test_deployment_modules_load_no_simulator(loaded, module):
    """No deployment module (design, controller, record, analyze, bump_test, identify) loads it."""
    assert [m for m in loaded[module] if m.split('.')[0] == 'cd_plant_sim'] == []


def test_controller_node_is_light(loaded):
    """The controller node loads neither python-control, slycot, matplotlib nor the DK code."""
    heavy = [m for m in loaded['cd_control.nodes.svd_controller']
             if m.split('.')[0] in HEAVY_FOR_CONTROLLER or m.startswith('cd_design.dk')]
    assert heavy == []


@pytest.mark.parametrize('module', ['cd_design.node', 'cd_design.design'])
def test_design_node_is_light(loaded, module):
    """The design node (and the IMC design) load python-control, slycot, matplotlib on use only."""
    assert [m for m in loaded[module]
            if m.split('.')[0] in {'control', 'matplotlib', 'slycot'}] == []


def test_rclpy_glue_of_cd_core_lives_in_its_ros_subpackage():
    """cd_core's pure modules import no ROS package; the node glue is cd_core.ros."""
    ros = {'rclpy', 'std_msgs', 'diagnostic_msgs', 'lifecycle_msgs', 'rcl_interfaces'}
    wrong = []
    for path in sorted((ROOT / 'cd_core').glob('*.py')):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ''] if isinstance(node, ast.ImportFrom) else [])
            wrong += [f'{path.name} imports {n}' for n in names if n.split('.')[0] in ros]
    assert wrong == []
    assert (ROOT / 'cd_core' / 'ros' / 'main.py').is_file()
