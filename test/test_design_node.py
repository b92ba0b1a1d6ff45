"""The design node in process: latched topics, parameter checks, ~/redesign."""

from cd_core.ros import codec
from cd_design.design_files import load_design
from cd_design.node import DesignNode, LATCHED_QOS, offline
import numpy as np
import pytest
from rcl_interfaces.msg import Log
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from ros_harness import json_of, RosHarness  # noqa: I100 - the test folder's own helper

pytestmark = pytest.mark.ros
ROSOUT_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def world():
    """Yield a harness with a running design node."""
    harness = RosHarness()
    harness.design = harness.add(DesignNode(context=harness.context))
    yield harness
    harness.close()


def test_latched_topics_reach_a_late_subscriber(world):
    """A subscriber created after publication still gets U, V, sigma, modes and the summary."""
    assert world.design.published == 1
    parts = {name: world.collect(Float64MultiArray, f'design/{name}', LATCHED_QOS)
             for name in ('U', 'V', 'sigma', 'modes')}
    summaries = world.collect(String, 'design/summary', LATCHED_QOS)
    world.spin_until(lambda: summaries and all(parts.values()))
    u = codec.from_msg(parts['U'][0], expected_shape=(650, 130))
    v = codec.from_msg(parts['V'][0], expected_shape=(130, 130))
    sigma = codec.from_msg(parts['sigma'][0], expected_shape=130)
    np.testing.assert_allclose((u * sigma) @ v.T, world.design.model.interaction_matrix(),
                               atol=1e-10)
    summary = json_of(summaries[0])
    # seed section 5.3: the continuous lambda* = 8.26 min; the default is the sampled loop's.
    paper_lambda = summary['sampled']['continuous_lambda_star_s']
    assert paper_lambda == pytest.approx(8.26 * 60, abs=0.05 * 60)
    assert summary['lambda_s'] == summary['sampled']['lambda_star_s']
    assert summary['sampled']['spectral_radius'] < 1.0
    assert summary['n_controlled'] == int(np.sum(sigma > 0.12))
    assert len(summary['mu_curve']['mu']) == 400


@pytest.mark.parametrize('name,value', [('epsilon', -1.0), ('lambda', 0.0),
                                        ('lambda', float('nan')), ('method', 'foo'),
                                        ('lambda', 'fast'), ('tau_p', -300.0)])
def test_bad_parameters_are_refused(world, name, value):
    """Epsilon -1, lambda 0 / NaN / 'fast', method 'foo' are refused and change nothing."""
    old_hash = world.design.design.design_hash
    client = AsyncParameterClient(world.probe, 'design')
    assert client.wait_for_services(timeout_sec=10.0)
    result = world.spin_for(client.set_parameters([Parameter(name, value=value)]))
    outcome = result.results[0]
    assert not outcome.successful and outcome.reason
    assert world.design.design.design_hash == old_hash
    assert world.design.published == 1


def test_changed_lambda_republishes_and_redesign_service(world):
    """A good lambda recomputes and republishes; ~/redesign republishes the same design."""
    summaries = world.collect(String, 'design/summary', LATCHED_QOS)
    world.spin_until(lambda: len(summaries) >= 1)
    logs = world.collect(Log, '/rosout', ROSOUT_QOS)
    client = AsyncParameterClient(world.probe, 'design')
    assert client.wait_for_services(timeout_sec=10.0)
    result = world.spin_for(client.set_parameters([Parameter('lambda', value=600.0)]))
    assert result.results[0].successful, result.results[0].reason
    world.spin_until(lambda: len(summaries) >= 2)
    assert json_of(summaries[-1])['lambda_s'] == 600.0
    world.spin_until(lambda: any(m.name == 'design' and m.msg.startswith('lambda: ')
                                 for m in logs))
    retune = [m.msg for m in logs if m.name == 'design' and m.msg.startswith('lambda: ')]
    assert retune[0].endswith(' -> 600.0') and retune[0] != 'lambda: 600.0 -> 600.0'
    service = world.probe.create_client(Trigger, 'design/redesign')
    assert service.wait_for_service(timeout_sec=10.0)
    response = world.spin_for(service.call_async(Trigger.Request()))
    assert response.success, response.message
    world.spin_until(lambda: len(summaries) >= 3)
    assert json_of(summaries[-1])['design_hash'] == json_of(summaries[-2])['design_hash']


def test_offline_design_files(tmp_path):
    """Offline design writes files that load back with the parameters it was given."""
    design = offline(None, str(tmp_path), ['epsilon:=0.2', 'tau_p:=480'])
    loaded = load_design(tmp_path)
    assert loaded.design_hash == design.design_hash
    assert loaded.epsilon == 0.2 and loaded.weights.tau_p_s == 480.0
    with pytest.raises(ValueError, match='unknown design parameter'):
        offline(None, str(tmp_path), ['lambada:=3'])


@pytest.mark.parametrize('text', ['600', '600.0', ' 6e2 '])
def test_lambda_accepts_a_numeric_string(world, text):
    """Lambda is dynamically typed, so a scenario's '600.0' is 600 s, not refused."""
    summaries = world.collect(String, 'design/summary', LATCHED_QOS)
    world.spin_until(lambda: len(summaries) >= 1)
    client = AsyncParameterClient(world.probe, 'design')
    assert client.wait_for_services(timeout_sec=10.0)
    result = world.spin_for(client.set_parameters([Parameter('lambda', value=text)]))
    assert result.results[0].successful, result.results[0].reason
    world.spin_until(lambda: len(summaries) >= 2)
    assert json_of(summaries[-1])['lambda_s'] == 600.0


def test_offline_lambda_string(tmp_path):
    """Offline, ``-p lambda:='80.0'`` (a YAML string) is lambda = 80 s like ``lambda:=80``."""
    as_text = offline(None, str(tmp_path / 'text'), ["lambda:='80.0'", 'method:=imc_pid'])
    as_number = offline(None, str(tmp_path / 'number'), ['lambda:=80', 'method:=imc_pid'])
    assert as_text.lambda_s == 80.0 and as_text.design_hash == as_number.design_hash


def test_no_computed_number_in_the_lambda_descriptions():
    """The mu-optimal lambda is computed (495.9 s), so no description states one."""
    from cd_control.nodes.svd_controller import PARAMETERS as CONTROLLER
    from cd_design.node import PARAMETERS as DESIGN
    texts = [s.description for s in CONTROLLER + DESIGN if s.name == 'lambda']
    assert len(texts) == 2
    assert not any('495' in text for text in texts)


def test_node_parameters_are_the_design_table():
    """One table (cd_design.params): the node's specs and compute_design refuse the same values."""
    from cd_core.ros.params import check_value
    from cd_design.node import PARAMETERS
    from cd_design.params import DESIGN_PARAMETERS, parse_design_params
    fields = ('name', 'default', 'description', 'units', 'minimum', 'maximum',
              'exclusive_minimum', 'choices', 'read_only', 'dynamic')
    assert [tuple(getattr(s, f) for f in fields) for s in PARAMETERS] == \
        [tuple(getattr(p, f) for f in fields) for p in DESIGN_PARAMETERS]
    specs = {s.name: s for s in PARAMETERS}
    for name, bad in (('epsilon', -1.0), ('n_frequencies', 10), ('w_p_gain', 0.0),
                      ('method', 'lqr'), ('lambda', 'fast'), ('lambda', float('nan')),
                      ('tau_p', -300.0), ('dk_reduced', 'yes'), ('sample_time', 0.0)):
        assert check_value(specs[name], bad), (name, bad)
        with pytest.raises(ValueError, match=name.split('_')[0]):
            parse_design_params({name: bad})
    for good in ('80', ' 8e1 ', 80, 80.0, 'AUTO'):
        assert check_value(specs['lambda'], good) is None
        assert parse_design_params({'lambda': good}).lambda_s in (80.0, None)
    assert parse_design_params({'tau_p': 480}).weights.tau_p_s == 480.0  # YAML's int seconds


def test_a_two_beam_model_is_designed_and_published(tmp_path):
    """moisture_two_beams: the scaled stacked SVD on the latched topics and in design files."""
    overrides = [Parameter('model', value='moisture_two_beams'),
                 Parameter('sample_time', value=30.0), Parameter('lambda', value=60.0)]
    harness = RosHarness()
    try:
        node = harness.add(DesignNode(context=harness.context, parameter_overrides=overrides))
        parts = {name: harness.collect(Float64MultiArray, f'design/{name}', LATCHED_QOS)
                 for name in ('U', 'V', 'sigma', 'modes')}
        summaries = harness.collect(String, 'design/summary', LATCHED_QOS)
        harness.spin_until(lambda: summaries and all(parts.values()))
    finally:
        harness.close()
    u = codec.from_msg(parts['U'][0], expected_shape=(466, 105))
    v = codec.from_msg(parts['V'][0], expected_shape=(105, 105))
    sigma = codec.from_msg(parts['sigma'][0], expected_shape=105)
    # The scaling of cd_design.stacked written out: w_y = 1 / sqrt(450) on the sheet (bins
    # 9..458, weight 1), 0 off it; w_u = 1 / 100 (both beams 0..100 %).
    w_y = np.where((np.arange(466) >= 9) & (np.arange(466) <= 458), 1.0 / np.sqrt(450.0), 0.0)
    scaled = w_y[:, None] * node.model.interaction_matrix() * 100.0
    np.testing.assert_allclose((u * sigma) @ v.T, scaled, rtol=0, atol=1e-12)
    summary = json_of(summaries[0])
    assert summary['model_fingerprint'] == node.model.fingerprint()
    assert [b['n_zones'] for b in summary['stacked']['beams']] == [91, 14]
    np.testing.assert_allclose(summary['stacked']['input_scale'], 0.01, rtol=1e-15)
    np.testing.assert_allclose(summary['stacked']['output_scale'], w_y, rtol=1e-15)
    assert summary['lambda_s'] == 60.0 and summary['sampled']['spectral_radius'] < 1.0
    design = offline(None, str(tmp_path), ['model:=moisture_two_beams', 'sample_time:=30.0',
                                           'lambda:=60.0'])
    loaded = load_design(tmp_path)
    assert loaded.design_hash == design.design_hash == summary['design_hash']
    np.testing.assert_allclose(loaded.extras['output_scale'], w_y, rtol=1e-15)


def test_pairs_differing_in_lag_get_the_stacked_svd_only(tmp_path):
    """A lag no delay equalises: U, V, sigma of G_s, no robust design; its reason names it."""
    import yaml
    from beam_cases import shared_beam_cfg
    from cd_core.model import ModelError
    from cd_design.stacked import stacked_problem
    cfg = shared_beam_cfg()
    cfg['responses'][2]['dynamics'] = {'theta_s': 30.0, 'tau_s': 60.0}
    path = tmp_path / 'differing.yaml'
    path.write_text(yaml.safe_dump(cfg))
    reason = 'weight/steambox: tau 60 s'
    with pytest.raises(ModelError, match=reason):
        offline(None, str(tmp_path / 'out'), [f'model:={path}'])
    assert not (tmp_path / 'out').exists()
    harness = RosHarness()
    try:
        node = harness.add(DesignNode(context=harness.context,
                                      parameter_overrides=[Parameter('model', value=str(path))]))
        parts = {name: harness.collect(Float64MultiArray, f'design/{name}', LATCHED_QOS)
                 for name in ('U', 'V', 'sigma')}
        summaries = harness.collect(String, 'design/summary', LATCHED_QOS)
        harness.spin_until(lambda: summaries and all(parts.values()))
        client = AsyncParameterClient(harness.probe, 'design')
        assert client.wait_for_services(timeout_sec=10.0)
        refused = harness.spin_for(client.set_parameters([Parameter('lambda', value=600.0)]))
    finally:
        harness.close()
    assert node.design is None and node.published == 1
    summary = json_of(summaries[0])
    assert summary['robust_design'] is False and reason in summary['reason']
    assert not refused.results[0].successful and reason in refused.results[0].reason
    u = codec.from_msg(parts['U'][0], expected_shape=(766, 100))
    v = codec.from_msg(parts['V'][0], expected_shape=(100, 100))
    sigma = codec.from_msg(parts['sigma'][0], expected_shape=100)
    problem = stacked_problem(node.model)
    np.testing.assert_allclose((u * sigma) @ v.T, problem.scaled_gain, rtol=0, atol=1e-12)
    np.testing.assert_allclose(summary['stacked']['input_scale'], problem.input_scale)


def test_the_coater_is_designed_for_p0_and_says_so(tmp_path, capsys):
    """
    T = 15 s: designed for exp(-60 s) / (40 s + 1) with the blade 2 samples late, said where seen.

    The model file: blade pairs 30 s, steam box 60 s, so the blade waits 30 s = 2 samples and
    its pairs pay 30 s; at T = 20 s that is 1.5 samples, refused with the reason, no files.
    """
    from cd_design.node import main
    from rclpy.qos import DurabilityPolicy
    coater = ['model:=coater_two_dead_times']
    assert main(['design', '--offline', '--out', str(tmp_path / 'offline'), '-p', coater[0],
                 '-p', 'sample_time:=15.0']) == 0
    printed = capsys.readouterr().out
    assert 'p_0(s) = exp(-60 s) / (40 s + 1)' in printed
    assert 'beam blade 2 samples (30 s)' in printed and 'moisture/blade +30 s' in printed
    design = load_design(tmp_path / 'offline')
    np.testing.assert_array_equal(design.extras['beam_delay_samples'], [2.0, 0.0])
    np.testing.assert_array_equal(design.extras['measurement_delay_samples'], [0.0, 0.0])
    assert (design.theta_s, design.tau_s) == (60.0, 40.0)
    assert main(['design', '--offline', '--out', str(tmp_path / 'refused'), '-p', coater[0],
                 '-p', 'sample_time:=20.0']) == 2
    assert '30 s = 1.5 samples of T = 20 s' in capsys.readouterr().err
    assert not (tmp_path / 'refused').exists()
    overrides = [Parameter('model', value='coater_two_dead_times'),
                 Parameter('sample_time', value=15.0)]
    harness = RosHarness()
    try:
        logs = harness.collect(Log, '/rosout', QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        harness.add(DesignNode(context=harness.context, parameter_overrides=overrides))
        summaries = harness.collect(String, 'design/summary', LATCHED_QOS)
        harness.spin_until(lambda: summaries and any('p_0(s)' in m.msg for m in logs))
    finally:
        harness.close()
    summary = json_of(summaries[0])
    assert summary['design_hash'] == design.design_hash
    compensation = summary['stacked']['compensation']
    assert (compensation['theta_s'], compensation['tau_s']) == (60.0, 40.0)
    assert compensation['beam_delay_samples'] == {'blade': 2, 'steam_box': 0}
    assert compensation['measurement_delay_samples'] == {'coat_weight': 0, 'moisture': 0}
    assert compensation['added_delay_s'] == {'coat_weight/blade': 30.0,
                                             'moisture/blade': 30.0, 'moisture/steam_box': 0.0}
    assert [m.msg for m in logs if 'p_0(s)' in m.msg] == [compensation['note']]
