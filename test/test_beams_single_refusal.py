"""
Single-beam tools refuse a multi-beam model file at start, in one line naming what to run.

Reference: the contract (docs/interfaces.md): plant_sim, svd_controller and mpc_controller
read single-beam files only; their multi-beam counterparts are beam_plant_sim,
beam_svd_controller and beam_mpc_controller. The refusal is made once, in cd_core.model.
"""

import subprocess

from beam_cases import one_beam_cfg  # noqa: I100
from cd_core.beams import load_beam_model
from cd_core.model import load_model, model_from_dict, ModelError
import pytest
from test_installed import installed, installed_env  # noqa: I100 - test folder helper
import yaml


def test_load_model_refuses_a_multi_beam_file_naming_the_beam_executables(tmp_path):
    """load_model and model_from_dict refuse beams:; load_beam_model still reads the file."""
    path = tmp_path / 'one_beam.yaml'
    path.write_text(yaml.safe_dump(one_beam_cfg()))
    for load in (lambda: load_model(path), lambda: load_model('moisture_two_beams'),
                 lambda: model_from_dict(one_beam_cfg())):
        with pytest.raises(ModelError, match='multi-beam') as refused:
            load()
        for name in ('beam_plant_sim', 'beam_svd_controller', 'beam_mpc_controller'):
            assert name in str(refused.value)
    assert load_beam_model(path).n_zones == 91
    assert load_beam_model('moisture_two_beams').n_zones == 91 + 14
    assert load_model('paper_machine').n_actuators == 130  # single-beam files unchanged


@pytest.mark.ros
@pytest.mark.parametrize('name', ['plant_sim', 'svd_controller', 'mpc_controller'])
def test_single_beam_executables_refuse_a_multi_beam_model_at_start(name):
    """Exit 2, one line on stderr naming beam_<name>."""
    done = subprocess.run([installed(name), '--ros-args', '-p', 'model:=moisture_two_beams'],
                          capture_output=True, text=True, timeout=60, env=installed_env())
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().count('\n') == 0
    assert f'beam_{name} for {name}' in done.stderr
