"""
Multi-beam model files through the package's executables (issue 15, item 2).

Reference: the contract (docs/interfaces.md): plant_sim, svd_controller and mpc_controller
given a multi-beam model run their multi-beam nodes under their own names, on the beam topics;
the design executable designs the scaled stacked problem of such a file.
"""

import json
import signal
import subprocess

from beam_cases import one_beam_cfg  # noqa: I100
from cd_core.model import load_model, model_from_dict
from cd_core.ros import codec
from cd_core.ros.qos import DATA_QOS
from cd_design.design_files import load_design
import pytest
from std_msgs.msg import Float64MultiArray, String
from test_installed import installed, installed_env  # noqa: I100 - test folder helper
import yaml


def test_load_model_reads_both_kinds(tmp_path):
    """load_model and model_from_dict take a multi-beam file; single-beam files unchanged."""
    path = tmp_path / 'one_beam.yaml'
    path.write_text(yaml.safe_dump(one_beam_cfg()))
    assert load_model(path).n_zones == model_from_dict(one_beam_cfg()).n_zones == 91
    assert load_model('moisture_two_beams').n_zones == 91 + 14
    assert load_model('paper_machine').n_actuators == 130


@pytest.mark.ros
@pytest.mark.parametrize('controller', ['svd_controller', 'mpc_controller'])
def test_the_single_beam_executables_run_a_multi_beam_model(harness, controller):
    """plant_sim and a controller given moisture_two_beams: the beam topics, the same names."""
    model = load_model('moisture_two_beams')
    children = [subprocess.Popen([installed(name), '--ros-args', '-p',
                                  'model:=moisture_two_beams'],
                                 env=installed_env(), stderr=subprocess.PIPE, text=True)
                for name in ('plant_sim', controller)]
    # The lockstep plant starts once its profile has a subscriber: let that be the controller.
    harness.spin_until(lambda: harness.probe.count_subscribers('/profile/moisture') >= 1,
                       timeout_s=90.0)
    setpoints = {beam.name: harness.collect(Float64MultiArray, f'actuator_setpoints/{beam.name}',
                                            DATA_QOS) for beam in model.beams}
    statuses = harness.collect(String, f'{controller}/status', DATA_QOS)
    profiles = harness.collect(Float64MultiArray, 'profile/moisture', DATA_QOS)
    try:
        harness.spin_until(lambda: len(statuses) >= 3 and all(setpoints.values())
                           and profiles, timeout_s=90.0)
    finally:
        for child in children:
            child.send_signal(signal.SIGINT)
        codes = [child.wait(timeout=30) for child in children]
    assert codes == [0, 0], [child.stderr.read() for child in children]
    for beam in model.beams:
        assert codec.from_msg(setpoints[beam.name][-1]).size == beam.n_zones
    assert codec.from_msg(profiles[-1]).size == model.measurements[0].n_bins
    assert json.loads(statuses[-1].data)['samples'] >= 1


def test_design_executable_designs_a_multi_beam_model(tmp_path):
    """The design executable, --offline, of moisture_two_beams writes the stacked design."""
    done = subprocess.run([installed('design'), '--offline', '--out', str(tmp_path), '-p',
                           'model:=moisture_two_beams', '-p', 'sample_time:=30.0', '-p',
                           'lambda:=60.0'],
                          capture_output=True, text=True, timeout=120, env=installed_env())
    assert done.returncode == 0, done.stderr
    loaded = load_design(tmp_path)
    assert loaded.u.shape == (466, 105) and loaded.extras['input_scale'].shape == (105,)
    assert loaded.model_fingerprint == load_model('moisture_two_beams').fingerprint()
