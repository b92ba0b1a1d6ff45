"""
``demo --scenario moisture_two_beams`` (issue 15, item 6): the loops end where predicted.

Reference values: the steady-state QPs of cd_control.steady_state (checked against independent
closed loops and scipy's bounded least squares in test_beams_steady_state.py); the issue's
2 % agreement between prediction and closed loop.
"""

import json

from beam_cases import one_beam_cfg  # noqa: I100 - test folder helper
from cd_control.demo import main
from cd_core.model import model_from_dict
from cd_plant_sim.beam_plant import BeamPlant
import numpy as np
import pytest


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


def test_beam_plant_dynamics_and_delay():
    """A pair with tau 60 s and 60 s dead time: nothing for 2 samples, then 1 - exp(-k T/tau)."""
    cfg = one_beam_cfg()
    cfg['responses'][0]['dynamics'] = {'theta_s': 60.0, 'tau_s': 60.0}
    model = model_from_dict(cfg)
    gain = model.interaction_matrix()
    u0, u1 = np.full(91, 50.0), np.full(91, 60.0)
    plant = BeamPlant(model, 30.0, np.zeros(model.n_bins), u0)
    np.testing.assert_allclose(plant.profile(), gain @ u0, rtol=1e-12)
    seen = []
    for _ in range(5):
        plant.step(u1)
        seen.append(plant.profile())
    for k, profile in enumerate(seen, start=1):
        # The step enters after the 2-sample dead time; then the first-order response.
        fraction = 0.0 if k <= 2 else 1.0 - np.exp(-(k - 2) * 30.0 / 60.0)
        np.testing.assert_allclose(profile, gain @ (u0 + fraction * (u1 - u0)), rtol=0,
                                   atol=1e-12)
    with pytest.raises(ValueError, match='finite'):
        plant.step(np.full(91, np.nan))
