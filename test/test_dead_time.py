"""
The dead-time compensation the SVD controller applies (cd_control.svd.dead_time), no ROS.

References: the delay line's definition out_j[k] = in_j[k - k_j] (invariants on random
sequences); the coater's pairs (config/models/coater_two_dead_times.yaml: blade 30 s, steam box
60 s, tau 40 s; at T = 15 s the blade's commands wait 2 samples and every pair is p_0 with
theta_0 = 60 s); and the nominal closed loop of one mode of the p_0 design, written here from
eq. (25), (31) and the step-invariant plant z^-4 (1 - a) / (z - a), a = exp(-T / tau): every mode
of an IMC design has the same loop (the mode controller is k / sigma_i).
"""

import json

from cd_control.svd.controller import SvdController
from cd_control.svd.dead_time import DeadTimeCompensation, DelayLine
from cd_control.svd.design_input import ControllerDesign
from cd_control.svd.scaling import ModelScaling
from cd_core.model import load_model, model_from_dict, ModelError
from cd_design.node import summary_message
from cd_design.stacked import model_design
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest
import yaml

T_S, TAU_S, THETA0_S, LAMBDA_S = 15.0, 40.0, 60.0, 170.0
DELAY0 = int(THETA0_S / T_S)  # 4 samples from command to profile, every pair


@pytest.fixture(name='coater', scope='module')
def fixture_coater():
    """Return the coater model and its IMC-PI design of p_0 at T = 15 s, epsilon 0."""
    model = load_model('coater_two_dead_times')
    design = ControllerDesign.from_design(model_design(model, {
        'sample_time': T_S, 'epsilon': 0.0, 'method': 'imc_pi', 'lambda': LAMBDA_S}), model)
    return model, design


def test_a_delay_line_returns_each_block_k_samples_late():
    """Blocks of 3, 2 and 4 values delayed 2, 0 and 5 samples: out_j[k] = in_j[k - k_j]."""
    sizes, delays = (3, 2, 4), (2, 0, 5)
    line = DelayLine(sizes, delays)
    rng = np.random.default_rng(1)
    inputs = rng.standard_normal((30, 9))
    outputs = np.array([line.push(x) for x in inputs])
    lag = np.repeat(delays, sizes)
    for j in range(9):
        for k in range(30):  # before k_j samples: the first input (the bumpless fill)
            assert outputs[k, j] == inputs[max(k - lag[j], 0), j]
    np.testing.assert_array_equal(line.last, outputs[-1])
    assert not line.is_identity and DelayLine((5,), (0,)).is_identity


def test_fill_makes_the_next_outputs_and_fill_where_only_the_zones_given():
    """After fill(u) the next k outputs are u; fill_where replaces one zone in flight and out."""
    line = DelayLine((2, 2), (3, 1))
    for k in range(5):
        line.push(np.full(4, float(k)))
    line.fill(np.array([7.0, 8.0, 9.0, 10.0]))
    first = line.push(np.zeros(4))
    np.testing.assert_array_equal(first, [7.0, 8.0, 9.0, 10.0])
    mask = np.array([False, True, False, False])
    line.fill_where(mask, np.full(4, -1.0))
    assert line.last.tolist() == [7.0, -1.0, 9.0, 10.0]
    out = [line.push(np.full(4, 5.0)) for _ in range(4)]
    # Zone 1: all 3 entries in flight replaced (the 0 pushed after the fill too), then 5.
    assert [o[1] for o in out] == [-1.0, -1.0, -1.0, 5.0]
    assert [o[0] for o in out] == [7.0, 7.0, 0.0, 5.0]
    assert [o[2] for o in out] == [0.0, 5.0, 5.0, 5.0]  # the 1-sample block
    with pytest.raises(ValueError, match='values for a delay line'):
        line.push(np.zeros(3))
    with pytest.raises(ValueError, match='one delay >= 0'):
        DelayLine((2,), (-1,))


def test_the_coater_delays_its_blade_two_samples_and_a_bad_period_is_refused():
    """k_blade = 30 s / 15 s, nothing else; T = 20 s cannot delay 30 s by whole samples."""
    model = load_model('coater_two_dead_times')
    comp = DeadTimeCompensation.of(model, T_S)
    assert comp.delays == ((2, 0), (0, 0)) and comp.commands.delays == (2, 0)
    assert comp.summary()['beam_delay_samples'] == {'blade': 2, 'steam_box': 0}
    assert comp.summary()['theta_s'] == THETA0_S
    with pytest.raises(ModelError, match='whole samples'):
        DeadTimeCompensation.of(model, 20.0)
    assert DeadTimeCompensation.of(load_model('paper_machine'), 20.0).is_identity


def test_a_design_with_other_delays_is_refused_and_one_of_p0_taken():
    """The refusal names both sets of delays; a design stating none but made for p_0 is taken."""
    comp = DeadTimeCompensation.of(load_model('coater_two_dead_times'), T_S)
    assert comp.refusal([2.0, 0.0], [0.0, 0.0], THETA0_S, TAU_S) is None
    assert comp.refusal(None, None, THETA0_S, TAU_S) is None
    reason = comp.refusal([0.0, 0.0], [0.0, 0.0], 30.0, TAU_S)
    assert 'beam blade 0' in reason and 'beam blade 2' in reason
    assert 'p_0(s) with theta 60 s' in comp.refusal(None, None, 30.0, TAU_S)


def nominal_mode_response(samples: int, lambda_s: float = LAMBDA_S) -> np.ndarray:
    """
    Return e[k] / e[0] of one mode's nominal loop after a step disturbance at k = 0.

    IMC-PI at sigma = 1 (eq. 31): K_c = tau / lambda, integral time tau, the step-invariant
    integrator q+ = q + T e; the plant w+ = a w + (1 - a) (v[k - 4] - v0), e = -(d + w). The
    controller starts bumplessly on the error it finds (its offset takes K_c e[0] out: the
    first command is where the actuators are), so v - v0 = K_c (e - e[0] + q / tau).
    """
    kc, a = TAU_S / lambda_s, np.exp(-T_S / TAU_S)
    w, q, moves = 0.0, 0.0, [0.0] * DELAY0
    errors = []
    for _ in range(samples):
        e = -(1.0 + w)  # disturbance 1 in this mode
        errors.append(e)
        moves.append(kc * (e - errors[0] + q / TAU_S))  # v - v0
        q += T_S * e
        w = a * w + (1.0 - a) * moves[-1 - DELAY0]
    return np.array(errors) / errors[0]


def lockstep(model, design, delays: bool, samples: int, lambda_s: float = LAMBDA_S):
    """
    Run plant_sim's simulator and the SVD controller (the node's construction) in lockstep.

    Returns the mode errors U^T (t - y_c) (samples x r) of the profile the controller acts on.
    """
    scaling = ModelScaling.of(model, True)
    bank = design.mode_bank(lambda_s, 0.0, 'pi', model, T_S)
    ctl = SvdController(design.u, design.v, bank, design.controlled(0.0), scaling.limits,
                        interaction=scaling.gain, sigma=design.sigma)
    ctl.set_target(scaling.target)
    comp = DeadTimeCompensation.of(model, T_S)
    limits = model.limits()
    u0 = 0.5 * (limits.lower + limits.upper)  # mid-range
    # Small, smooth actuator-shaped disturbances (2-3 % of the range: no limit binds) plus
    # an unreachable part.
    wave = np.concatenate([(0.02 + 0.01 * b) * (beam.maximum - beam.minimum) * np.sin(
        2 * np.pi * (1.3 - 0.5 * b) * np.linspace(0.0, 1.0, beam.n_zones) + b)
        for b, beam in enumerate(model.beams)])
    rng = np.random.default_rng(4)
    disturbance = -model.interaction_matrix() @ wave + 1e-3 * rng.standard_normal(model.n_bins)
    sim = PlantSimulator(model, SimulatorConfig(
        sample_time_s=T_S, disturbance='step_profile',
        disturbance_params={'values': disturbance}, start_positions=tuple(u0)))
    ctl.start(scaling.positions(u0))
    errors = []
    for _ in range(samples):
        profile = scaling.profile(sim.profile())
        seen = comp.profiles.push(profile) if delays else profile
        errors.append(design.u.T @ (scaling.target - seen))
        step = ctl.update(seen)
        assert not step.held and not np.any(step.saturated), step.reason
        out = comp.commands.push(step.setpoints) if delays else step.setpoints
        realized = sim.step(scaling.actuators(out))
        np.testing.assert_allclose(realized, scaling.actuators(out), rtol=0, atol=1e-12)
    return np.array(errors)


def test_every_mode_of_the_compensated_loop_is_the_p0_design_nominal_loop(coater):
    """
    With the delays, e_i[k] = s[k] e_i[0] for every mode, s the nominal loop above.

    The stacked loop is exactly p_0(s) G (whole samples, no limit binding): agreement to
    1.5e-14 of the largest e_i[0] is reached (round-off of 40 samples, seen); 1e-13 asserted.
    Without the delays (the same controller on the true pairs) the modes depart from it by
    0.14 of it (seen); 0.1 asserted.
    """
    model, design = coater
    expected = nominal_mode_response(40)
    scale = np.max(np.abs(lockstep(model, design, True, 1)[0]))
    compensated = lockstep(model, design, True, 40)
    np.testing.assert_allclose(compensated, np.outer(expected, compensated[0]), rtol=0,
                               atol=1e-13 * scale)
    assert abs(expected[-1]) < 0.05 < expected[12]  # it settles (and is not settled at once)
    naive = lockstep(model, design, False, 40)
    assert np.max(np.abs(naive - np.outer(expected, naive[0]))) > 0.1 * scale


def loop_matrix(design: ControllerDesign, lags: np.ndarray, lambda_s: float) -> np.ndarray:
    """
    Return the state matrix of the scaled loop: zone lags of the plant, the IMC-PI modes.

    State [z, q, h_1 .. h_D]: z (n) the plant's filtered moves, z+ = a z + (1 - a) du[k - D_j];
    q (r) the mode integrators, q+ = q + T U^T e with U^T e = -S V^T z (homogeneous part);
    h_d = du[k - d]; du = V S^-1 K_c (q / tau_I + U^T e).
    """
    v_mat, sigma = design.v, design.sigma
    n, r = v_mat.shape
    kc, a, depth = TAU_S / lambda_s, np.exp(-T_S / TAU_S), int(max(lags))
    size = n + r + depth * n
    big = np.zeros((size, size))
    err_z = -(sigma[:, None] * v_mat.T)  # U^T e = -S V^T z
    du_z = v_mat @ (kc * err_z / sigma[:, None])
    du_q = v_mat @ np.diag(kc / (TAU_S * sigma))
    du = np.hstack([du_z, du_q, np.zeros((n, depth * n))])  # du[k] from the state
    z, q = slice(0, n), slice(n, n + r)
    big[z, z] = a * np.eye(n)
    for j, lag in enumerate(lags):
        row = du[j] if lag == 0 else np.eye(size)[n + r + (lag - 1) * n + j]
        big[j] += (1.0 - a) * row
    big[q, z] = T_S * err_z
    big[q, q] = np.eye(r)
    if depth:
        big[n + r:n + r + n] = du  # h_1 = du[k - 1]
        for d in range(1, depth):
            rows = slice(n + r + d * n, n + r + (d + 1) * n)
            big[rows, n + r + (d - 1) * n:n + r + d * n] = np.eye(n)
    return big


def test_closed_loop_poles_with_and_without_the_delays(coater):
    """
    The compensated loop's poles are those of one mode's loop; without the delays they move.

    One mode: (z - 1)(z - a) z^4 + K_c (1 - a)(z - 1 + T / tau) = 0 (the loop above); the
    stacked loop matrix with every zone lagging 4 samples (blade 2 + 2 compensated, steam box
    4) has the same spectral radius (1e-14 seen, 1e-12 asserted); with the blade's true 2
    samples it is 0.8693 against 0.8575 (seen: the modes mix and the slowest is slower; both
    stable): more than 0.005 apart asserted.
    """
    model, design = coater
    kc, a = TAU_S / LAMBDA_S, np.exp(-T_S / TAU_S)
    poly = np.polymul(np.polymul([1.0, -1.0], [1.0, -a]), [1.0] + [0.0] * DELAY0)
    poly = np.polyadd(poly, kc * (1.0 - a) * np.array([1.0, -1.0 + T_S / TAU_S]))
    rho_mode = np.max(np.abs(np.roots(poly)))
    blade = np.arange(model.n_zones) < 30
    rho = {name: np.max(np.abs(np.linalg.eigvals(loop_matrix(design, lags, LAMBDA_S))))
           for name, lags in (('compensated', np.full(model.n_zones, DELAY0)),
                              ('naive', np.where(blade, 2, DELAY0)))}
    assert rho['compensated'] == pytest.approx(rho_mode, abs=1e-12)
    assert abs(rho['naive'] - rho_mode) > 5e-3
    assert rho_mode < 1.0


def test_measurement_delays_make_a_two_scanner_model_p0():
    """
    One beam seen by a near (30 s) and a far (60 s) gauge: the near profile waits 2 samples.

    The compensated loop then again follows the nominal mode loop (1e-13, as above).
    """
    cfg = yaml.safe_load(open('config/models/coater_two_dead_times.yaml'))
    cfg['beams'] = cfg['beams'][:1]
    cfg['responses'] = [dict(r, dynamics={'theta_s': 30.0 if r['measurement'] == 'coat_weight'
                                          else 60.0, 'tau_s': TAU_S})
                        for r in cfg['responses'] if r['beam'] == 'blade']
    model = model_from_dict(cfg)
    comp = DeadTimeCompensation.of(model, T_S)
    assert comp.delays == ((0,), (2, 0))
    design = ControllerDesign.from_design(model_design(model, {
        'sample_time': T_S, 'epsilon': 0.0, 'method': 'imc_pi', 'lambda': LAMBDA_S}), model)
    assert design.stated_delays('measurement_delay_samples') == [2.0, 0.0]
    expected = nominal_mode_response(40)
    compensated = lockstep(model, design, True, 40)
    scale = np.max(np.abs(compensated[0]))
    np.testing.assert_allclose(compensated, np.outer(expected, compensated[0]), rtol=0,
                               atol=1e-13 * scale)


def test_the_design_topic_states_the_delays_the_controller_checks():
    """design/summary of an IMC design of the coater lists the delays (topics carry no extras)."""
    model = load_model('coater_two_dead_times')
    design = model_design(model, {'sample_time': T_S, 'epsilon': 0.0, 'method': 'imc_pi',
                                  'lambda': LAMBDA_S})
    summary = json.loads(summary_message(design, model).data)
    # The file's coater: the blade (beam 0) waits 30 s / 15 s = 2 samples, nothing else.
    assert summary['details'] == {'beam_delay_samples': [2.0, 0.0],
                                  'measurement_delay_samples': [0.0, 0.0]}
    received = ControllerDesign.from_arrays(design.u, design.v, design.sigma,
                                            design.modes.to_rows(), summary, model)
    assert received.stated_delays('beam_delay_samples') == [2.0, 0.0]
