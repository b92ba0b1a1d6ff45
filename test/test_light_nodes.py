"""
Light nodes: a node loads only what it runs.

scipy.signal (0.7 s of imports) is for discretizing transfer functions and scipy.optimize
(0.5 s) for the design searches; the controller node running an IMC-PI design file needs
neither, and the plant simulator without perturbations needs no scipy at all. Checked in a
fresh interpreter that builds the node and runs a sample, so a lazy import that the first
sample would trigger is caught too. bench/bench_startup.py measures the start-up time.
"""

import subprocess
import sys

from conftest import ROOT
import pytest

HEAVY = ('scipy.signal', 'scipy.optimize', 'control', 'slycot', 'matplotlib')

CONTROLLER_SAMPLE = """
import sys
import numpy as np
import rclpy
from rclpy.parameter import Parameter
from cd_control.nodes.svd_controller import SvdControllerNode
from cd_core.ros import codec
design_dir = sys.argv[1]
rclpy.init()
node = SvdControllerNode(parameter_overrides=[Parameter('design_file', value=design_dir)])
node._on_positions(codec.to_msg(np.zeros(130), 'actuator'))
node._on_profile(codec.to_msg(0.01 * np.ones(650), 'sensor'))
assert node.last_step is not None and not node.last_step.held, node.state
print('\\n'.join(sorted(sys.modules)))
node.destroy_node()
rclpy.shutdown()
"""


def loaded_after(code: str, *args: str) -> list:
    """Run ``code`` in a fresh interpreter; return the modules it lists on stdout."""
    out = subprocess.run([sys.executable, '-c', code, *args], check=True, capture_output=True,
                         text=True, cwd=ROOT, timeout=120)
    return out.stdout.split()


def heavy_in(modules: list) -> list:
    """Return the modules of HEAVY packages or subpackages in a list of module names."""
    return [m for m in modules if any(m == h or m.startswith(h + '.') for h in HEAVY)]


@pytest.mark.ros
def test_controller_node_runs_a_sample_without_heavy_modules(paper_design_folder):
    """Build svd_controller on an IMC-PI design file and answer a profile: no heavy module."""
    assert heavy_in(loaded_after(CONTROLLER_SAMPLE, str(paper_design_folder))) == []


def test_plant_sim_node_imports_no_scipy():
    """Importing the plant_sim node loads no scipy module (perturbations load it on demand)."""
    modules = loaded_after('import sys, cd_plant_sim.node; print("\\n".join(sys.modules))')
    assert [m for m in modules if m.split('.')[0] == 'scipy'] == []


def test_monitor_recorder_and_the_qp_check_import_no_scipy():
    """cd_monitor and record load no scipy at import; the QP solvers' start check none either."""
    code = ('import sys, cd_control.nodes.cd_monitor, cd_control.nodes.record\n'
            'from cd_core.qp import PROJECTION_SOLVERS, require_qp_solvers\n'
            'require_qp_solvers(PROJECTION_SOLVERS)\n'
            'print("\\n".join(sys.modules))')
    modules = loaded_after(code)
    assert 'cd_control.nodes.cd_monitor' in modules and 'cd_core.qp' in modules
    assert [m for m in modules if m.split('.')[0] == 'scipy'] == []
