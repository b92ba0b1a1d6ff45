"""
Test-wide environment: DDS on loopback, a private ROS domain, logs inside the build folder.

Set before anything imports rclpy, so every node and child process of the suite inherits it.
A test that starts ROS (a Context, in process or in a child) carries the ``ros`` marker:
``make test-fast`` leaves those out, and a test without the marker cannot start ROS (below).
"""

import os
from pathlib import Path
import sys

import pytest

ROOT = Path(__file__).resolve().parent.parent

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# Each run its own domain (1..100) unless the caller chose one (the Makefile does).
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
# pytest-xdist (make test runs two workers): worker k talks on the run's domain + 101 k, so the
# workers' nodes never see each other (Fast DDS takes domains 0..232).
if os.environ.get('PYTEST_XDIST_WORKER', '').startswith('gw'):
    os.environ['ROS_DOMAIN_ID'] = str((int(os.environ['ROS_DOMAIN_ID'])
                                       + 101 * int(os.environ['PYTEST_XDIST_WORKER'][2:])) % 232)
os.environ.setdefault('ROS_LOG_DIR', str(ROOT / 'build' / 'ros_log'))
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

#: The domain of a test without the ``ros`` marker: rcl refuses a domain id that is not a
#: number, so neither the test nor a child it starts can make a Context.
NOT_ROS_DOMAIN = 'unmarked-test-mark-it-pytest.mark.ros'


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Refuse rclpy.init in a test without the ``ros`` marker, its fixtures and its children."""
    if item.get_closest_marker('ros') is not None:
        # An in-process rclpy.init with '--log-level warn' (a quiet demo or bringup) sets the
        # process-wide default severity, which outlives its context: INFO again for this test.
        logging = sys.modules.get('rclpy.logging')
        if logging is not None:
            logging.set_logger_level('', logging.LoggingSeverity.INFO)
        yield
        return
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv('ROS_DOMAIN_ID', NOT_ROS_DOMAIN)
        context = sys.modules.get('rclpy.context')
        if context is not None:  # in process, say why (children see rcl's own refusal)

            def refuse(*args, **kwargs):
                raise RuntimeError(f'{item.nodeid} starts ROS: mark it pytest.mark.ros')
            patch.setattr(context.Context, 'init', refuse)
        yield


@pytest.fixture(name='harness')
def fixture_harness():
    """Yield a private rclpy world (test/ros_harness.py), closed afterwards."""
    from ros_harness import RosHarness  # here, not above: after the environment is set
    world = RosHarness()
    yield world
    world.close()


@pytest.fixture(name='paper', scope='module')
def fixture_paper():
    """
    Return the paper machine, its SVD, its mask and an IMC-PI mode-bank factory.

    epsilon 0.12, lambda 495.6 s, T = 20 s: the paper's section 5.3 design.
    """
    from cd_core.model import load_model
    from cd_design.siso import imc_mode_bank, imc_parameters
    from cd_design.svd import plant_svd
    model = load_model('paper_machine')
    svd = plant_svd(model.interaction_matrix())
    controlled = svd.controlled(0.12)

    def bank():
        return imc_mode_bank(imc_parameters('pi', 495.6, model.theta_s, model.tau_s),
                             svd.sigma, controlled, 20.0)
    return model, svd, controlled, bank


@pytest.fixture(name='paper_design_folder', scope='session')
def fixture_paper_design_folder(tmp_path_factory):
    """
    Return a folder holding the paper machine's IMC-PI design at lambda 495.6 s (design_file).

    Designed once per run (its mu analysis takes seconds); the tests only read it.
    """
    from cd_core.model import load_model
    from cd_design.design import compute_design
    from cd_design.design_files import save_design
    folder = tmp_path_factory.mktemp('paper_design')
    save_design(compute_design(load_model('paper_machine'), {'lambda': 495.6}), folder)
    return folder
