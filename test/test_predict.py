"""
The ``predict`` executable (issue 15, item 3): its report, its files, bad input refused.

Reference values: 2-sigma before computed here with numpy from the profile file; the steady
states from the core (cd_control.predict.steady_state, checked against closed loops in
test_beams_steady_state.py); without limits the least-squares residual over all modes
(cd_core.metrics.best_achievable, an independent projection).
"""

import json
import subprocess

from beam_cases import case_model, case_profile  # noqa: I100 - test folder helper
from cd_control.launch.predict import main
from cd_control.predict.steady_state import predict
from cd_core.metrics import best_achievable
from cd_core.model import load_model
from cd_design.stacked import stacked_problem
import numpy as np
import pytest
from test_installed import installed, installed_env  # noqa: I100 - test folder helper


@pytest.fixture(name='files')
def fixture_files(tmp_path):
    """Write the two-beam case's profile (.npy) and positions (text) into tmp_path."""
    model = case_model('two_beams')
    profile, u0 = case_profile(model)
    np.save(tmp_path / 'profile.npy', profile)
    np.savetxt(tmp_path / 'positions.txt', u0)
    return tmp_path, profile, u0


def test_report_of_the_two_beam_case(files, capsys):
    """By default mode_space: 2-sigma before/after, zones at a limit, best epsilon, files."""
    folder, profile, u0 = files
    out = folder / 'report'
    assert main(['moisture_two_beams', '--profile', str(folder / 'profile.npy'), '--positions',
                 str(folder / 'positions.txt'), '--out', str(out)]) == 0
    summary = json.loads((out / 'prediction.json').read_text())
    model = load_model('moisture_two_beams')
    sheet = model.on_sheet()
    measured = summary['measurements'][0]
    assert measured['two_sigma_before'] == pytest.approx(2 * np.std(profile[sheet]), rel=1e-12)
    core = predict(stacked_problem(model), profile, u0, 'svd_constrained')
    assert measured['two_sigma_after'] == pytest.approx(2 * np.std(core.profile[sheet]),
                                                        rel=1e-9)
    assert measured['two_sigma_mpc'] == pytest.approx(measured['two_sigma_after'], rel=1e-3)
    assert sum(summary['zones_at_limit'].values()) == int(np.count_nonzero(core.at_limit))
    offer = summary['best_epsilon']
    searched = [row['two_sigma'] for row in offer['searched']]
    assert offer['combined_two_sigma_after'] == min(searched)
    np.testing.assert_allclose(np.loadtxt(out / 'setpoints.csv', delimiter=','),
                               core.setpoints, rtol=0, atol=1e-9)
    for name in ('profiles.png', 'setpoints.png', 'profile_after.csv'):
        assert (out / name).stat().st_size > 0
    printed = capsys.readouterr().out
    assert 'devronizer' in printed and 'best epsilon' in printed


def test_clipping_and_mpc_reports(files, capsys):
    """Today's clipping SVD is predicted worse than the MPC; --controller mpc reports it."""
    folder, _, _ = files
    common = ['moisture_two_beams', '--profile', str(folder / 'profile.npy'), '--positions',
              str(folder / 'positions.txt'), '--no-plots']
    assert main(common + ['--constraint-handling', 'clipping', '--out',
                          str(folder / 'svd')]) == 0
    assert main(common + ['--controller', 'mpc', '--out', str(folder / 'mpc')]) == 0
    svd = json.loads((folder / 'svd' / 'prediction.json').read_text())
    mpc = json.loads((folder / 'mpc' / 'prediction.json').read_text())
    assert svd['strategy'] == 'svd_clipping' and mpc['strategy'] == 'mpc'
    assert not (folder / 'svd' / 'profiles.png').exists()
    after = svd['measurements'][0]['two_sigma_after']
    assert after > 1.4 * mpc['measurements'][0]['two_sigma_after']
    assert svd['best_epsilon']['combined_two_sigma_after'] < after
    assert svd['setpoints_unique'] and mpc['setpoints_unique']  # all modes: one fixed point


def test_epsilon_flags_setpoints_that_are_not_unique(files, capsys):
    """With uncontrolled modes and limits active the report says the setpoints may differ."""
    folder, _, _ = files
    assert main(['moisture_two_beams', '--profile', str(folder / 'profile.npy'), '--positions',
                 str(folder / 'positions.txt'), '--epsilon-fraction', '0.2', '--no-plots',
                 '--out', str(folder / 'eps')]) == 0
    summary = json.loads((folder / 'eps' / 'prediction.json').read_text())
    assert summary['modes_controlled'] == 73 and not summary['setpoints_unique']
    assert 'setpoints not unique' in capsys.readouterr().out


def test_single_beam_model_without_limits_is_least_squares(tmp_path):
    """paper_machine has no limits in its file: the prediction is the least-squares residual."""
    model = load_model('paper_machine')
    profile = np.sin(np.arange(650) / 20.0) + 0.1 * np.cos(np.arange(650) / 3.0)
    np.savetxt(tmp_path / 'profile.txt', profile)
    assert main(['paper_machine', '--profile', str(tmp_path / 'profile.txt'), '--out',
                 str(tmp_path / 'out'), '--no-plots']) == 0
    summary = json.loads((tmp_path / 'out' / 'prediction.json').read_text())
    residual = best_achievable(profile, np.linalg.svd(model.interaction_matrix(),
                                                      full_matrices=False)[0])
    assert summary['measurements'][0]['two_sigma_after'] == pytest.approx(
        2 * np.std(residual), rel=1e-6)
    assert summary['zones_at_limit'] == {'actuators': 0}


@pytest.mark.parametrize('change,reason', [
    (lambda f: np.save(f / 'profile.npy', np.zeros(465)), '465 values, the model needs 466'),
    (lambda f: np.savetxt(f / 'positions.txt', np.full(105, 120.0)), 'outside the actuator'),
    (lambda f: (f / 'positions.txt').write_text('a b c\n'), 'cannot read positions'),
    (lambda f: np.save(f / 'profile.npy', np.r_[np.zeros(20), np.nan, np.zeros(445)]),
     '1 missing (NaN/Inf) bins on the sheet'),
])
def test_bad_files_refused_with_one_line(files, capsys, change, reason):
    """A bad profile or positions file: exit 2, one line naming it, nothing written."""
    folder, _, _ = files
    change(folder)
    code = main(['moisture_two_beams', '--profile', str(folder / 'profile.npy'),
                 '--positions', str(folder / 'positions.txt'), '--out', str(folder / 'out')])
    err = capsys.readouterr().err
    assert code == 2 and reason in err and err.count('\n') == 1
    assert not (folder / 'out').exists()


def test_bad_arguments_exit_two(files, capsys):
    """An unknown model and a missing --profile give exit 2 and one line."""
    folder, _, _ = files
    assert main(['no_such_machine', '--profile', str(folder / 'profile.npy')]) == 2
    assert 'no_such_machine' in capsys.readouterr().err
    assert main(['moisture_two_beams']) == 2
    assert 'required: --profile' in capsys.readouterr().err


def test_installed_predict_runs(files):
    """The colcon-installed ``predict`` answers --help and runs with --ros-args."""
    folder, _, _ = files
    done = subprocess.run([installed('predict'), '--help'], capture_output=True, text=True,
                          timeout=60, env=installed_env())
    assert done.returncode == 0 and 'usage' in done.stdout.lower()
    done = subprocess.run([installed('predict'), 'moisture_two_beams', '--profile',
                           str(folder / 'profile.npy'), '--positions',
                           str(folder / 'positions.txt'), '--ros-args', '-p', 'x:=1'],
                          capture_output=True, text=True, timeout=60, env=installed_env())
    assert done.returncode == 0, done.stderr
    assert 'zones at a limit' in done.stdout


def test_off_sheet_bins_may_be_missing(files, tmp_path):
    """Missing bins off the sheet (0..8, 459..465) change nothing: those bins weigh nothing."""
    folder, profile, u0 = files
    holes = profile.copy()
    holes[:9] = holes[459:] = np.nan
    np.save(folder / 'holes.npy', holes)
    for name, out in (('profile.npy', 'full'), ('holes.npy', 'holes')):
        assert main(['moisture_two_beams', '--profile', str(folder / name), '--positions',
                     str(folder / 'positions.txt'), '--no-plots', '--out',
                     str(tmp_path / out)]) == 0
    full, cut = (json.loads((tmp_path / o / 'prediction.json').read_text())
                 for o in ('full', 'holes'))
    assert cut['measurements'] == full['measurements']


def test_mean_free_mpc_prediction_is_the_centred_least_squares(files):
    """
    --mean-free: the MPC's steady state minimises the on-sheet variance, not the mean square.

    Reference: the same QP written here in actuator units with the centring matrix
    (I - 11^T/N on the sheet), solved by OSQP directly (eps 1e-10, polished) over the model's
    range and bend limits; 2-sigma to 1e-6 relative (achieved about 1e-9).
    """
    import osqp
    from scipy import sparse
    folder, profile, u0 = files
    out = folder / 'centred'
    assert main(['moisture_two_beams', '--profile', str(folder / 'profile.npy'), '--positions',
                 str(folder / 'positions.txt'), '--controller', 'mpc', '--mean-free',
                 '--no-plots', '--out', str(out)]) == 0
    model = load_model('moisture_two_beams')
    sheet = model.on_sheet()
    gain = model.interaction_matrix()[sheet]
    d = (profile - model.interaction_matrix() @ u0)[sheet]
    centre = np.eye(gain.shape[0]) - 1.0 / gain.shape[0]
    a, b = centre @ gain, centre @ d
    limits = model.limits()
    rows, low, high = limits.rows()
    n = gain.shape[1]
    solver = osqp.OSQP()
    solver.setup(P=sparse.csc_matrix(a.T @ a), q=a.T @ b,
                 A=sparse.vstack([sparse.identity(n), rows]).tocsc(),
                 l=np.concatenate([limits.lower, low]), u=np.concatenate([limits.upper, high]),
                 eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=200000, verbose=False)
    result = solver.solve()
    assert result.info.status_val == 1, result.info.status
    expected = 2 * np.std(gain @ result.x + d)
    summary = json.loads((out / 'prediction.json').read_text())
    assert summary['mean_free']
    assert summary['measurements'][0]['two_sigma_after'] == pytest.approx(expected, rel=1e-6)
    plain = predict(stacked_problem(model), profile, u0, 'mpc')
    assert expected <= 2 * np.std(plain.profile[sheet]) * (1 + 1e-6)


def test_single_beam_limits_from_flags_and_the_mean_free_optimum(tmp_path, capsys):
    """
    The paper machine under the tight demo limits: --mean-free gives the least 2-sigma.

    Reference: scipy's SLSQP minimum of the centred 2-sigma under |u| <= 0.5 and |bending| <=
    0.1 (test_line_scenarios.constrained_best, 0.05749 lbs), to 1e-5 relative (SLSQP's own
    accuracy, about 1e-6). The plain MPC optimum weighs the mean too: higher 2-sigma. A
    multi-beam file refuses the flags (its limits are in the file).
    """
    from test_line_scenarios import constrained_best  # noqa: I100 - test folder helper
    from reference_values import streak_profile_from_formula
    np.savetxt(tmp_path / 'streak.txt', streak_profile_from_formula())
    flags = ['paper_machine', '--profile', str(tmp_path / 'streak.txt'), '--controller', 'mpc',
             '--actuator-min', '-0.5', '--actuator-max', '0.5', '--max-bending', '0.1',
             '--no-plots']
    assert main(flags + ['--mean-free', '--out', str(tmp_path / 'free')]) == 0
    assert main(flags + ['--out', str(tmp_path / 'plain')]) == 0
    free, plain = (json.loads((tmp_path / name / 'prediction.json').read_text())
                   for name in ('free', 'plain'))
    best = free['measurements'][0]['two_sigma_after']
    assert best == pytest.approx(constrained_best(), rel=1e-5)
    assert plain['measurements'][0]['two_sigma_after'] > 1.5 * best
    setpoints = np.loadtxt(tmp_path / 'free' / 'setpoints.csv', delimiter=',')
    assert np.max(np.abs(setpoints)) <= 0.5 + 1e-9
    assert main(['moisture_two_beams', '--profile', str(tmp_path / 'streak.txt'),
                 '--max-bending', '1']) == 2
    assert 'single-beam' in capsys.readouterr().err
