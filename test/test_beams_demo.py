"""
``demo --scenario moisture_two_beams`` (issue 15, item 6): the loops end where predicted.

Reference values: the steady-state QPs of cd_control.predict.steady_state (checked against
independent
closed loops and scipy's bounded least squares in test_beams_steady_state.py); the issue's
2 % agreement between prediction and closed loop.
"""

import json

from cd_control.launch.demo import main
import numpy as np


def test_demo_two_beams_ends_where_predicted(tmp_path, capsys):
    """60 simulated minutes: each loop's 2-sigma within 2 % of its prediction; plots written."""
    assert main(['--scenario', 'moisture_two_beams', '--minutes', '60', '--out',
                 str(tmp_path)]) == 0
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    assert metrics['samples'] == 120
    for name, loop in metrics['loops'].items():
        np.testing.assert_allclose(loop['two_sigma_simulated'], loop['two_sigma_predicted'],
                                   rtol=0.02, err_msg=name)
    loops = metrics['loops']
    assert loops['svd_constrained']['two_sigma_simulated'][0] <= 1.10 * loops['mpc'][
        'two_sigma_simulated'][0]
    assert loops['svd_clipping']['two_sigma_simulated'][0] > 1.4 * loops['mpc'][
        'two_sigma_simulated'][0]
    for name in ('profiles.png', 'setpoints.png', 'two_sigma.png'):
        assert (tmp_path / name).stat().st_size > 0
    assert 'svd_constrained' in capsys.readouterr().out
