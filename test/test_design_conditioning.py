"""
Well-conditioned stored controllers and no silent fallbacks in the DK design (issue 11, item 6).

The conditioned realization is checked against independent computations: the frequency response
of the raw ZOH controller evaluated here (``ss_response``, a grid of its own up to Nyquist), its
DC gain, the poles kept, and the sampled mu of both realizations. Each fallback is forced (a
patched function) and must give its flag and a RuntimeWarning, or an error with its reason.
"""

from cd_core.lti import Lti, ss_response
from cd_core.model import load_model
from cd_core.weights import Weights
from cd_design import dk, dk_discrete, hinf
from cd_design.design import compute_design
from cd_design.design_files import load_design, save_design
from cd_design.dk import dk_full_order
from cd_design.dk_discrete import discrete_mu, discretize_controller
from cd_design.generalized_plant import siso_generalized_plant
from cd_design.realization import conditioned_realization
import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.slow  # DK syntheses (not in make test-fast)

THETA_S, TAU_S, T_S = 120.0, 31.98, 20.0


@pytest.fixture(scope='module')
def design():
    """Return the DK design of section 5.2 (Pade model; about 3 s)."""
    return dk_full_order(THETA_S, TAU_S, Weights(), T_S)


def test_stored_controller_is_well_conditioned_and_unchanged(design):
    """cond(A) <= 1e8 (raw ZOH: > 1e15), same response to 1e-5, same sampled mu to 1e-5."""
    raw = discretize_controller(design.controller, T_S, 'zoh')
    assert np.linalg.cond(raw.a) > 1e15  # poles at z ~ 1e-16 (exp(-2.19 rad/s x 20 s))
    stored = design.discrete
    assert stored.dt == T_S and np.linalg.cond(stored.a) <= 1e8
    assert design.conditioning.cond_a == pytest.approx(np.linalg.cond(stored.a))
    assert stored.order < raw.order
    omega = np.linspace(1e-7, np.pi / T_S, 997)  # linear up to Nyquist: not the module's grid
    z = np.exp(1j * omega * T_S)
    k_raw, k_new = ss_response(*raw, z)[:, 0, 0], ss_response(*stored, z)[:, 0, 0]
    np.testing.assert_allclose(k_new, k_raw, rtol=1e-5)
    dc = [float((c @ np.linalg.solve(np.eye(a.shape[0]) - a, b) + d)[0, 0])
          for a, b, c, d in (tuple(raw), tuple(stored))]
    assert dc[1] == pytest.approx(dc[0], rel=1e-5)
    # The integral action: the near-integrator of w_P (pole 6.7e-6 rad/s) is kept exactly.
    slow = np.max(np.abs(np.linalg.eigvals(raw.a)))
    assert np.max(np.abs(np.linalg.eigvals(stored.a))) == pytest.approx(slow, rel=1e-9)
    omega_mu = np.logspace(np.log10(1e-4 / 60), np.log10(0.999 * np.pi / T_S), 300)
    mu_raw = discrete_mu(raw, THETA_S, TAU_S, Weights(), T_S, omega_mu)[1].max()
    mu_new = discrete_mu(stored, THETA_S, TAU_S, Weights(), T_S, omega_mu)[1].max()
    assert mu_new == pytest.approx(mu_raw, rel=1e-5)
    assert design.peak_mu_discrete == pytest.approx(1.32, abs=0.005)  # the README's figure
    assert design.flags == ()


def test_conditioning_keeps_unstable_poles_and_refuses_a_continuous_controller():
    """An unstable pole stays, a z ~ 1e-14 pole becomes z = 1e-6; a continuous K is refused."""
    with pytest.raises(ValueError, match='discrete'):
        conditioned_realization(Lti(np.array([[-1.0]]), [1.0], [1.0], [[0.0]]))
    poles = np.array([1.02, 0.9, 1e-14])
    # A similarity transform with cond about 1e3 hides the modal form.
    rng = np.random.default_rng(5)
    t = rng.standard_normal((3, 3)) @ np.diag([1.0, 30.0, 1e3])
    a = t @ np.diag(poles) @ np.linalg.inv(t)
    k = Lti(a, t @ np.array([1.0, 2.0, 3.0]), np.array([1.0, -1.0, 0.5]) @ np.linalg.inv(t),
            [[0.1]], dt=T_S)
    result = conditioned_realization(k)
    new = np.sort(np.abs(np.linalg.eigvals(result.system.a)))
    np.testing.assert_allclose(new, [1e-6, 0.9, 1.02], rtol=1e-9)
    # Residue r = 1.5 of the fast pole: the response moves by about 2 r 1e-6 / |K|.
    z = np.exp(1j * np.linspace(1e-4, np.pi / T_S, 500) * T_S)
    np.testing.assert_allclose(result.system.at(z), k.at(z), rtol=1e-4)
    assert result.response_change < 1e-4 and result.cond_a < 1e8


def test_design_yaml_reports_cond_a_and_flags(tmp_path):
    """design.yaml holds controller_cond_a (<= 1e8 for DK) and the (empty) flags list."""
    model = load_model('paper_machine')
    design = compute_design(model, {'method': 'dk_full_order'})
    save_design(design, tmp_path)
    doc = yaml.safe_load((tmp_path / 'design.yaml').read_text())
    cond = max(np.linalg.cond(a) for a in design.modes.a[design.controlled])
    assert doc['controller_cond_a'] == pytest.approx(cond) and cond <= 1e8
    assert doc['flags'] == []
    assert doc['details']['cond_a_unconditioned'] > 1e15
    assert doc['details']['realization_response_change'] < 1e-4
    assert load_design(tmp_path).flags == ()


def _failing_job4(real):
    """Return an sb10ad that fails whenever the suboptimal controller (job=4) is asked for."""
    from slycot.exceptions import SlycotArithmeticError

    def sb10ad(*args, job=1, **kwargs):
        if job == 4:
            raise SlycotArithmeticError('forced by the test', 1)
        return real(*args, job=job, **kwargs)
    return sb10ad


def test_hinf_bisection_fallback_is_flagged(monkeypatch):
    """sb10ad failing at every margin: the job=1 controller, flagged and warned about."""
    import slycot

    g = siso_generalized_plant(THETA_S, TAU_S, Weights(), 1.0)
    good = hinf.hinf_synthesis(g, 2.0)
    assert good.fallback == '' and good.gamma == pytest.approx(1.001 * good.gamma_opt)
    monkeypatch.setattr(slycot, 'sb10ad', _failing_job4(slycot.sb10ad))
    with pytest.warns(RuntimeWarning, match='job=1'):
        syn = hinf.hinf_synthesis(g, 2.0)
    assert 'job=1' in syn.fallback and syn.gamma == syn.gamma_opt
    with pytest.warns(RuntimeWarning, match='job=1'):
        result = dk_full_order(THETA_S, TAU_S, Weights(), T_S, max_steps=2)
    assert [f[:9] for f in result.flags] == ['k_step_0:', 'k_step_1:']


def test_non_finite_bracket_is_flagged(monkeypatch):
    """An H-inf norm that is not finite no longer becomes gamma = 10 silently."""
    monkeypatch.setattr(dk, 'hinf_norm', lambda g, k: float('inf'))
    with pytest.warns(RuntimeWarning, match='not finite'):
        result = dk_full_order(THETA_S, TAU_S, Weights(), T_S, max_steps=2)
    assert len(result.flags) == 2 and all('not finite' in f for f in result.flags)
    assert 'IMC-PI' in result.flags[0] and 'previous K-step' in result.flags[1]
    assert result.peak_mu < 1.0  # the bisection still found its controllers


def test_changed_realization_is_flagged(monkeypatch):
    """A conditioned response that moved by more than the tolerance: flag and warning."""
    monkeypatch.setattr(dk_discrete, 'REALIZATION_TOLERANCE', 1e-9)  # the change is about 1e-6
    with pytest.warns(RuntimeWarning, match='conditioned realization'):
        result = dk_full_order(THETA_S, TAU_S, Weights(), T_S, max_steps=2)
    assert [f.split(':')[0] for f in result.flags] == ['discrete', 'reduced_discrete']


def test_unstable_reduced_order_is_refused_or_flagged(monkeypatch, tmp_path):
    """A requested unstable order: ValueError; none found automatically: flag and warning."""
    monkeypatch.setattr(dk_discrete, 'closed_loop_stable', lambda g, k: False)  # reductions only
    with pytest.raises(ValueError, match='reduced order 4'):
        dk_full_order(THETA_S, TAU_S, Weights(), T_S, max_steps=2, reduced_order=4)
    with pytest.warns(RuntimeWarning, match='no balanced truncation'):
        design = compute_design(load_model('paper_machine'), {'method': 'dk_full_order'})
    assert any(f.startswith('reduced: no balanced truncation') for f in design.flags)
    assert design.info['reduced_order'] == design.info['order']
    save_design(design, tmp_path)
    doc = yaml.safe_load((tmp_path / 'design.yaml').read_text())
    assert doc['flags'] == list(design.flags)
    assert load_design(tmp_path).flags == design.flags


def test_ill_conditioned_stored_controller_is_flagged(monkeypatch):
    """A stored mode controller above cond(A) = 1e8 is flagged with a warning (forced here)."""
    from cd_design import design as design_module

    pid = compute_design(load_model('paper_machine'), {'method': 'imc_pid'})
    # The PID's A = diag(1, exp(-T / tau_F)) (cd_design.siso): cond(A) = exp(T / tau_F).
    assert pid.summary().controller_cond_a == pytest.approx(
        np.exp(T_S / imc_filter_time_constant_s(pid)), rel=1e-12)
    assert pid.flags == ()
    monkeypatch.setattr(design_module, 'MAX_COND_A', 1.1)
    with pytest.warns(RuntimeWarning, match='cond'):
        flagged = compute_design(load_model('paper_machine'), {'method': 'imc_pid'})
    assert flagged.flags and flagged.flags[0].startswith('controller_cond_a:')


def imc_filter_time_constant_s(design):
    """Return tau_F = lambda theta / (2 (lambda + theta)) of the IMC-PID, eq. (30)."""
    return design.lambda_s * design.theta_s / (2.0 * (design.lambda_s + design.theta_s))


def test_padding_states_do_not_count_in_cond_a():
    """A PID with theta = 0 is a PI padded to order 2 (A = diag(1, 0)): its cond(A) is 1."""
    from cd_design.design import mode_cond_a
    from cd_design.siso import imc_mode_bank, imc_parameters

    sigma, on = np.array([1.0, 0.3, 0.01]), np.array([True, True, False])
    padded = imc_mode_bank(imc_parameters('pid', 500.0, 0.0, TAU_S), sigma, on, T_S)
    assert np.linalg.cond(padded.a[0]) > 1e300 or not np.isfinite(np.linalg.cond(padded.a[0]))
    assert mode_cond_a(padded, on) == 1.0
    pid = imc_mode_bank(imc_parameters('pid', 500.0, THETA_S, TAU_S), sigma, on, T_S)
    tau_f = 500.0 * THETA_S / (2.0 * (500.0 + THETA_S))  # eq. (30)
    assert mode_cond_a(pid, on) == pytest.approx(np.exp(T_S / tau_f), rel=1e-12)
