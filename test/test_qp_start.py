"""
The QP solvers' start-time check: a missing solver stops a node at start with one line.

``cd_core.qp.require_qp_solvers`` and ``run_node``'s ``qp_solvers``, before rclpy starts. A
missing package is simulated by ``importlib.util.find_spec`` answering None for it.
"""

import argparse
import importlib.util

from cd_core.qp import PROJECTION_SOLVERS, QP_SOLVERS, QpSolverMissing, require_qp_solvers
from cd_core.ros.main import run_node
import pytest


def _without(monkeypatch, *names):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, 'find_spec',
                        lambda name, *args: None if name in names else real(name, *args))


def test_every_installed_solver_passes():
    """This environment has every back-end (requirements.txt): no error."""
    require_qp_solvers(QP_SOLVERS)
    assert set(PROJECTION_SOLVERS) <= set(QP_SOLVERS)


def test_a_missing_solver_is_named_with_its_pip_command(monkeypatch):
    """The message names the missing solver(s) only and says how to install them."""
    _without(monkeypatch, 'osqp', 'proxsuite')
    with pytest.raises(QpSolverMissing) as raised:
        require_qp_solvers(QP_SOLVERS)
    assert str(raised.value).startswith('QP solver osqp, proxsuite not installed (pip install '
                                        'osqp proxsuite')
    require_qp_solvers(('daqp',))  # the one that is there


def test_an_unknown_solver_is_refused():
    """A name that is no back-end is a ValueError naming the back-ends."""
    with pytest.raises(ValueError, match="unknown QP solver 'cplex'; one of daqp"):
        require_qp_solvers(('cplex',))


def test_run_node_stops_at_start_with_one_line(monkeypatch, capsys):
    """Exit 1 and one stderr line; the node is never built (rclpy never starts)."""
    _without(monkeypatch, 'daqp')
    built = []
    code = run_node('svd_controller', argparse.ArgumentParser(prog='svd_controller'),
                    lambda options: built.append(options), (), ['svd_controller'],
                    qp_solvers=PROJECTION_SOLVERS)
    err = capsys.readouterr().err
    assert code == 1 and not built
    assert err.splitlines() == ['svd_controller: cannot start: QP solver daqp not installed '
                                '(pip install daqp; docs/deployment.md)']
