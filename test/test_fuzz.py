"""
Bad input, generated (issue 7, item 2): messages, parameters, design files and bags.

Hypothesis drives the nodes' callbacks directly, in process (deterministic, no DDS): random
``Float64MultiArray`` layouts, lengths and values on every subscription of plant_sim and
svd_controller, random strings and JSON on ``design/summary``, random values and types for
every parameter of the three nodes, corrupted design files for ``design_file``, and corrupted
bags for ``analyze``. A smaller run sends random messages over DDS into a running loop.

The rules: never a crash, never a non-finite setpoint out, and every rejection says why.
Each test writes how many cases it ran (and their outcomes) into
``build/reliability_counts.json`` and asserts a minimum; docs/reliability.md quotes them.
Examples are derandomized, so every run tries the same cases.
"""

from collections import Counter
import contextlib
from dataclasses import replace
import hashlib
import io
import json
import math
from pathlib import Path
import pickle
import shutil

from cd_control.launch import analyze as analyze_cli
from cd_control.nodes.svd_controller import LATCHED_QOS
from cd_control.nodes.svd_controller import PARAMETERS as CONTROLLER_PARAMETERS
from cd_control.nodes.svd_controller import SvdControllerNode
from cd_control.svd.design_input import ControllerDesign
from cd_core.model import load_model
from cd_core.ros import codec
from cd_core.ros.params import get_values
from cd_design.design import compute_design
from cd_design.design_files import DesignFileError, load_design, save_design
from cd_design.node import design_params, DesignNode, summary_message
from cd_design.node import PARAMETERS as DESIGN_PARAMETERS
from cd_plant_sim.node import DATA_QOS, PlantSimNode
from cd_plant_sim.plant_params import PARAMETERS as PLANT_PARAMETERS, simulator_config
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
from hypothesis import given, HealthCheck, settings, strategies as st
from hypothesis.extra.numpy import arrays
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from ros_harness import RosHarness  # noqa: I100 - the test folder's own helper
from test_record_analyze import write_run_bag  # noqa: I100 - a synthetic bag, as there

pytestmark = [pytest.mark.ros, pytest.mark.filterwarnings('ignore::RuntimeWarning')]
ROOT = Path(__file__).resolve().parent.parent
COUNTS_FILE = ROOT / 'build' / 'reliability_counts.json'
M, N = 650, 130


def fuzz_settings(examples):
    """Return deterministic Hypothesis settings for a number of examples."""
    return settings(max_examples=examples, deadline=None, database=None, derandomize=True,
                    suppress_health_check=list(HealthCheck))


def record(name, outcomes, minimum):
    """Add a test's case counts to build/reliability_counts.json and check the minimum."""
    total = sum(outcomes.values())
    counts = {}
    if COUNTS_FILE.is_file():
        try:
            counts = json.loads(COUNTS_FILE.read_text())
        except ValueError:
            counts = {}
    counts[name] = {'cases': total, **dict(sorted(outcomes.items()))}
    COUNTS_FILE.parent.mkdir(parents=True, exist_ok=True)
    COUNTS_FILE.write_text(json.dumps(counts, indent=2, sort_keys=True) + '\n')
    assert total >= minimum, f'{name}: only {total} cases ran'


# -- strategies ------------------------------------------------------------------------------

#: Every double: NaN, +-Inf, +-1e308, subnormals; and ordinary values, often.
HOSTILE = st.floats(allow_nan=True, allow_infinity=True)
VALUES = st.one_of(st.floats(-2.0, 2.0), HOSTILE)
SIZES = st.one_of(st.integers(0, 1400), st.sampled_from([M, N, M * N, N * N, 2 ** 32 - 1]))
LABELS = st.sampled_from(['sensor', 'actuator', 'row', 'col', 'mode', 'coefficient', '', 'x' * 64])


def _message(dims, offset, data):
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=size, stride=stride)
                      for label, size, stride in dims]
    msg.layout.data_offset = offset
    msg.data = data.tolist()
    return msg


def raw_messages():
    """Return messages with any layout (0-3 dims, any sizes, strides, offset) and data."""
    return st.builds(_message,
                     st.lists(st.tuples(LABELS, SIZES, SIZES), max_size=3),
                     st.one_of(st.just(0), st.integers(0, 2000), st.just(2 ** 32 - 1)),
                     arrays(np.float64, st.integers(0, 1400), elements=VALUES, fill=VALUES))


def shaped_messages(shape, label):
    """Return well-formed messages of a shape, or one value off, holding hostile values."""
    rows = shape[0] if len(shape) == 2 else None
    lengths = st.sampled_from([shape[-1] - 1, shape[-1], shape[-1], shape[-1] + 1])
    made = lengths.map(lambda n: (rows, n) if rows else (n,))
    return made.flatmap(lambda s: arrays(np.float64, s, elements=VALUES, fill=VALUES)).map(
        lambda x: codec.to_msg(x, label if x.ndim == 1 else ('row', 'col')))


def messages(shape, label):
    """Return raw or well-formed messages for a subscription of a shape."""
    return st.one_of(raw_messages(), shaped_messages(shape, label))


JSON_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-2 ** 70, 2 ** 70), HOSTILE,
                         st.text(max_size=12))
JSON_VALUES = st.recursive(JSON_SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=8), inner, max_size=3)),
    max_leaves=6)
SUMMARY_KEYS = ('method', 'form', 'lambda_s', 'epsilon', 'sample_time_s', 'n_modes', 'weights',
                'design_hash', 'model_fingerprint', 'model_name', 'mu_peak')
WEIGHT_KEYS = ('w_io_gain', 'w_io_high_gain', 'w_io_time_constant_s', 'w_p_gain',
               'w_p_steady_state_error', 'tau_p_s', 'bogus')


def summaries(good):
    """Return design/summary texts: any text, or the good summary with fields replaced."""
    weights = st.dictionaries(st.sampled_from(WEIGHT_KEYS), st.one_of(HOSTILE, JSON_SCALARS),
                              max_size=3).map(lambda w: {**good['weights'], **w})
    changes = st.dictionaries(st.one_of(st.sampled_from(SUMMARY_KEYS), st.text(max_size=6)),
                              st.one_of(JSON_VALUES, weights), min_size=1, max_size=3)
    edited = changes.map(lambda c: json.dumps({**good, **c, 'design_hash': json.dumps(c)}))
    return st.one_of(st.text(max_size=200), JSON_VALUES.map(json.dumps), edited)


# -- fixtures --------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def paper():
    """Return the paper machine, its default design and a streak profile (open loop)."""
    model = load_model('paper_machine')
    design = compute_design(model, design_params({s.name: s.default
                                                  for s in DESIGN_PARAMETERS}))
    profile = PlantSimulator(model, SimulatorConfig(sample_time_s=20.0)).profile()
    return model, design, profile


def design_messages(design):
    """Return the design's five latched messages, by part."""
    return {'U': codec.to_msg(design.u), 'V': codec.to_msg(design.v),
            'sigma': codec.to_msg(design.sigma, ('mode',)),
            'modes': codec.to_msg(design.modes.to_rows(), ('mode', 'coefficient')),
            'summary': summary_message(design)}


class Capture:
    """Record what a publisher would have sent, decoded."""

    def __init__(self, publisher):
        self.values = []
        publisher.publish = self.values.append


@pytest.fixture
def controller(paper):
    """Yield a started svd_controller: the design parts fed, the actuators at 0."""
    model, design, profile = paper
    world = RosHarness()
    node = world.add(SvdControllerNode(context=world.context))
    node.setpoints = Capture(node._pub_setpoints)
    Capture(node._pub_status)
    for key, msg in design_messages(design).items():
        node._on_design_part(key, msg)
    node._on_positions(codec.to_msg(np.zeros(N), 'actuator'))
    node._on_profile(codec.to_msg(profile, 'sensor'))
    assert node.state == 'running'
    node.good = ControllerDesign.from_design(design, model)
    node.good_parts = dict(node._received)
    node.profile = profile
    yield node
    world.close()


def restore(node, parts=None):
    """Put the controller back on the good design, with ``parts`` as the received ones."""
    node._received = dict(parts or {})
    if node.design.design_hash != node.good.design_hash:
        node._take_design(node.good)
    node._pending_profile = None
    node._on_positions(codec.to_msg(np.zeros(N), 'actuator'))  # fresh: this sample's
    node._anchor(np.zeros(N))  # a clean start: no state left by the previous example


def check_still_controls(node):
    """Answer a good profile: the setpoints must be finite (and the status serializable)."""
    before = len(node.setpoints.values)
    node._on_profile(codec.to_msg(node.profile, 'sensor'))
    if node.controller.started:  # the positions of this sample: where it left them
        node._on_positions(codec.to_msg(node.controller.setpoints, 'actuator'))
    assert len(node.setpoints.values) == before + 1
    assert np.all(np.isfinite(codec.from_msg(node.setpoints.values[-1], N)))
    json.dumps(node.status())


def outcome_of(counter, before):
    """Return 'rejected' (checking the reason) if a counter grew since ``before``, else None."""
    if counter.count > before:
        assert counter.last_reason, 'a rejection without a reason'
        return 'rejected'
    return None


# -- messages, in process --------------------------------------------------------------------

def test_controller_subscriptions(controller):
    """Any message on profile, actuator_positions and design/{U,V,sigma,modes}: no crash."""
    node, outcomes = controller, Counter()
    shapes = {'profile': ((M,), 'sensor'), 'actuator_positions': ((N,), 'actuator'),
              'U': ((M, N), None), 'V': ((N, N), None), 'sigma': ((N,), 'mode'),
              'modes': ((N, 4), None)}

    # The other parts as received, under another hash: a fuzzed part completes a new design.
    parts = {**node.good_parts, 'summary': {**node.good_parts['summary'], 'design_hash': 'new'}}

    @fuzz_settings(500)
    @given(st.sampled_from(sorted(shapes)).flatmap(
        lambda key: st.tuples(st.just(key), messages(*shapes[key]))))
    def check(case):
        key, msg = case
        restore(node, parts)
        counter = node._designs if key in ('U', 'V', 'sigma', 'modes') else node._profiles
        before, sent = counter.count, len(node.setpoints.values)
        if key == 'profile':
            node._on_profile(msg)
        elif key == 'actuator_positions':
            node._on_positions(msg)
        else:
            node._on_design_part(key, msg)
        for out in node.setpoints.values[sent:]:
            assert np.all(np.isfinite(codec.from_msg(out, N)))
        result = outcome_of(counter, before)
        if result is None and key in ('U', 'V', 'sigma', 'modes'):
            # Not refused: a valid design (checked when taken), or a part still in flight.
            taken = node.design.design_hash != node.good.design_hash
            result = 'taken (a valid design)' if taken else 'kept waiting'
        outcomes[f'{key}: {result or "accepted"}'] += 1
        check_still_controls(node)

    check()
    record('controller subscriptions (in process)', outcomes, 500)
    assert sum(v for k, v in outcomes.items() if k.endswith('rejected')) > 100


def test_design_summary_strings(controller):
    """Any text, any JSON and edited summaries on design/summary: refused with a reason."""
    node, outcomes = controller, Counter()
    good = dict(node.good_parts['summary'])

    @fuzz_settings(300)
    @given(summaries(good))
    def check(text):
        restore(node, {k: v for k, v in node.good_parts.items() if k != 'summary'})
        before = node._designs.count
        node._on_design_part('summary', String(data=text))
        result = outcome_of(node._designs, before)
        if result is None:
            taken = node.design.design_hash != node.good.design_hash
            result = 'taken (a valid design)' if taken else 'kept waiting'
            if taken:
                assert json.dumps(node.design.summary, sort_keys=True) == json.dumps(
                    json.loads(text), sort_keys=True)
        outcomes[result] += 1
        check_still_controls(node)

    check()
    record('design/summary strings (in process)', outcomes, 300)
    assert outcomes['rejected'] > 100


@pytest.fixture
def plant():
    """Yield a lockstep plant_sim whose publishers are captured."""
    world = RosHarness()
    node = world.add(PlantSimNode(context=world.context))
    node.profiles = Capture(node._pub_profile['profile'])
    node.positions = Capture(node._pub_positions['actuators'])
    Capture(node._pub_disturbance['profile'])
    Capture(node._pub_status)
    yield node
    world.close()


def test_plant_setpoints(plant):
    """Any message on actuator_setpoints: refused with a reason, or applied; outputs finite."""
    outcomes = Counter()

    @fuzz_settings(300)
    @given(messages((N,), 'actuator'))
    def check(msg):
        plant.sim.reset()
        plant.waiting = True
        before, sent = plant.rejected_setpoints, len(plant.positions.values)
        plant._on_setpoints('actuators', msg)
        result = outcome_of(plant._rejections, before) or 'applied'
        outcomes[result] += 1
        if result == 'applied':
            applied = codec.from_msg(msg, N)
            assert plant.sim.step_index == 1 and len(plant.positions.values) == sent + 1
            for _ in range(max(plant.sim.delays.values()) + 1):  # until the move shows
                plant._advance(None)
            assert np.all(np.isfinite(codec.from_msg(plant.positions.values[-1], N)))
            if np.max(np.abs(applied)) < 1e100:
                assert np.all(np.isfinite(codec.from_msg(plant.profiles.values[-1], M)))
        else:
            assert plant.sim.step_index == 0

    check()
    record('plant_sim actuator_setpoints (in process)', outcomes, 300)
    assert outcomes['rejected'] > 100 and outcomes['applied'] > 10


# -- parameters ------------------------------------------------------------------------------

ANY_VALUE = st.one_of(st.booleans(), st.integers(-2 ** 63, 2 ** 63 - 1), HOSTILE,
                      st.text(max_size=20), st.lists(st.integers(-5, 5), max_size=3),
                      st.lists(st.floats(), min_size=1, max_size=3),
                      st.lists(st.text(max_size=3), min_size=1, max_size=3))


def near_valid(spec):
    """Return values of a spec's type, mostly inside its range or choices."""
    if isinstance(spec.default, bool):
        return st.booleans()
    if isinstance(spec.default, int):
        low = -10 if spec.minimum is None else int(spec.minimum)
        return st.integers(low - 2, low + 1000)
    if isinstance(spec.default, float):
        low = -1e3 if spec.minimum is None or math.isinf(spec.minimum) else spec.minimum
        high = 1e3 if spec.maximum is None or math.isinf(spec.maximum) else spec.maximum
        return st.one_of(st.floats(low, min(high, low + 1e3)), st.just(spec.default))
    if spec.choices:
        return st.sampled_from(list(spec.choices))
    return st.one_of(st.text(max_size=10), st.just(spec.default))


def parameter_sets(specs):
    """Return lists of distinct (name, value) pairs for a node's parameters."""
    pair = st.sampled_from(list(specs)).flatmap(
        lambda s: st.tuples(st.just(s.name), st.one_of(ANY_VALUE, near_valid(s))))
    return st.lists(pair, min_size=1, max_size=3, unique_by=lambda p: p[0])


def same(a, b):
    """Return whether two parameter values are equal (NaN equals NaN)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b if not isinstance(a, (list, tuple)) else \
        list(a) == list(b)


def check_parameter_sets(node, specs, examples, consistent):
    """Fuzz node.set_parameters(_atomically); check results, values and consistency."""
    outcomes = Counter()

    @fuzz_settings(examples)
    @given(parameter_sets(specs), st.booleans())
    def check(pairs, atomically):
        old = {name: node.get_parameter(name).value for name, _ in pairs}
        parameters = [Parameter(name, value=value) for name, value in pairs]
        if atomically:
            results = [node.set_parameters_atomically(parameters)] * len(parameters)
        else:
            results = node.set_parameters(parameters)
        for (name, value), result in zip(pairs, results):
            now = node.get_parameter(name).value
            if result.successful:
                outcomes['accepted'] += 1
                assert same(now, value), (name, value, now)
            else:
                outcomes['refused'] += 1
                assert result.reason, (name, value)
                assert same(now, old[name]), (name, value, now, old[name])
        consistent(node)

    check()
    return outcomes


def test_controller_parameters(controller):
    """Random values and types for every svd_controller parameter: never raises."""
    def consistent(node):
        values = get_values(node, CONTROLLER_PARAMETERS)
        assert node._values == values
        check_still_controls(node)
        if values['enabled'] and math.isinf(values['max_move']):
            u = codec.from_msg(node.setpoints.values[-1], N)
            assert u.min() >= values['actuator_min'] and u.max() <= values['actuator_max']

    outcomes = check_parameter_sets(controller, CONTROLLER_PARAMETERS, 250, consistent)
    record('svd_controller parameters', outcomes, 250)
    assert outcomes['refused'] > 50 and outcomes['accepted'] > 30


def test_plant_parameters(plant):
    """Random values and types for every plant_sim parameter: never raises."""
    def consistent(node):
        values = get_values(node, PLANT_PARAMETERS)
        assert node._values == values
        assert node.sim.config == simulator_config(node.model, values)
        node._advance(None)
        assert np.all(np.isfinite(codec.from_msg(node.positions.values[-1], N)))

    outcomes = check_parameter_sets(plant, PLANT_PARAMETERS, 250, consistent)
    record('plant_sim parameters', outcomes, 250)
    assert outcomes['refused'] > 50 and outcomes['accepted'] > 30


def test_design_parameters():
    """Random values and types for every design parameter: never raises, design follows."""
    world = RosHarness()
    try:
        node = world.add(DesignNode(context=world.context))

        def consistent(node):
            values = get_values(node, DESIGN_PARAMETERS)
            assert node._values == values
            assert node.design.method == values['method']
            assert node.design.epsilon == values['epsilon']

        # The full-order methods take 4 to 13 s a design: fuzzed as names, not chosen.
        specs = [replace(s, choices=('imc_pi', 'imc_pid')) if s.name == 'method' else s
                 for s in DESIGN_PARAMETERS]
        outcomes = check_parameter_sets(node, specs, 30, consistent)
    finally:
        world.close()
    record('design parameters', outcomes, 30)
    assert outcomes['refused'] > 10


# -- design files ----------------------------------------------------------------------------

@pytest.fixture(scope='module')
def design_file(paper, tmp_path_factory):
    """Return the bytes of a good design.npz and of its design.yaml."""
    folder = tmp_path_factory.mktemp('good_design')
    npz, yaml_path = save_design(paper[1], folder)
    return npz.read_bytes(), yaml_path.read_bytes()


def corruptions(size):
    """Return ways to damage a file of ``size`` bytes."""
    positions = st.integers(0, size - 1)
    return st.one_of(
        st.tuples(st.just('truncate'), st.integers(0, size - 1)),
        st.tuples(st.just('flip'), st.lists(st.tuples(positions, st.integers(0, 255)),
                                            min_size=1, max_size=20)),
        st.tuples(st.just('flip header'), st.lists(st.tuples(
            st.one_of(st.integers(0, 600), st.integers(size - 2000, size - 1)),
            st.integers(0, 255)), min_size=1, max_size=6)),
        st.tuples(st.just('random bytes'), st.binary(max_size=3000)),
        st.tuples(st.just('meta_json'), JSON_VALUES),
        st.tuples(st.just('array'), st.tuples(
            st.sampled_from(['u', 'v', 'sigma', 'controlled', 'mode_rows', 'mu',
                             'format_version']),
            st.sampled_from(['float64', 'int64', 'bool', 'complex128', 'U3']),
            st.lists(st.integers(0, 140), max_size=2))),
        st.tuples(st.just('yaml'), st.text(max_size=300)))


def damage(good_npz, good_yaml, kind, how, folder):
    """Write a damaged design into folder; return the path to give design_file."""
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    npz, yaml_path = folder / 'design.npz', folder / 'design.yaml'
    data = bytearray(good_npz)
    if kind == 'truncate':
        data = data[:how]
    elif kind in ('flip', 'flip header'):
        for position, value in how:
            data[position] = value
    elif kind == 'random bytes':
        data = bytearray(how)
    npz.write_bytes(bytes(data))
    if kind in ('meta_json', 'array'):
        with np.load(io.BytesIO(good_npz), allow_pickle=False) as loaded:
            content = {key: loaded[key] for key in loaded.files}
        if kind == 'meta_json':
            content['meta_json'] = np.array(json.dumps(how))
        else:
            key, dtype, shape = how
            content[key] = np.ones(shape, dtype=dtype)
        with open(npz, 'wb') as handle:
            np.savez(handle, **content)
    yaml_path.write_text(how) if kind == 'yaml' else yaml_path.write_bytes(good_yaml)
    return npz


def test_design_files_for_design_file(controller, design_file, tmp_path):
    """Damaged design files for design_file: refused with a reason; the design stays."""
    node, outcomes = controller, Counter()
    good_npz, good_yaml = design_file

    @fuzz_settings(150)
    @given(corruptions(len(good_npz)))
    def check(corruption):
        restore(node)
        path = damage(good_npz, good_yaml, *corruption, tmp_path / 'case')
        try:
            load_design(path)
            loaded = 'loads'
        except DesignFileError:
            loaded = 'DesignFileError'
        except Exception as err:  # noqa: B902 - counted: load_design's contract leaks
            loaded = f'leaked {type(err).__name__}'
        (result,) = node.set_parameters([Parameter('design_file', value=str(path))])
        if result.successful:
            assert loaded == 'loads'  # an intact design (the damage missed what counts)
            assert node.design.design_hash == node.good.design_hash
            assert node.set_parameters([Parameter('design_file', value='')])[0].successful
        else:
            assert result.reason and node.get_parameter('design_file').value == ''
            assert node.design.design_hash == node.good.design_hash
        outcomes[f"{corruption[0]}: {'accepted' if result.successful else 'refused'}, "
                 f'load_design {loaded}'] += 1
        check_still_controls(node)

    check()
    record('design files (design_file)', outcomes, 150)


@pytest.mark.parametrize('case', ['meta_json list', 'meta_json number', 'lambda_s text',
                                  'zip version'])
def test_load_design_raises_only_design_file_error(design_file, tmp_path, case):
    """The contract of load_design: any damage gives DesignFileError, nothing else."""
    good_npz, good_yaml = design_file
    if case == 'zip version':
        data = bytearray(good_npz)
        # 'version needed to extract' of the first member in the central directory: 16.4
        # (zipfile checks that one, not the local header's).
        data[data.index(b'PK\x01\x02') + 6] = 164
        path = tmp_path / 'design.npz'
        path.write_bytes(bytes(data))
    else:
        meta = json.loads(str(np.load(io.BytesIO(good_npz))['meta_json']))
        new = {'meta_json list': [[1]], 'meta_json number': 5,
               'lambda_s text': {**meta, 'lambda_s': 'x'}}[case]
        path = damage(good_npz, good_yaml, 'meta_json', new, tmp_path / 'case')
    with pytest.raises(DesignFileError):
        load_design(path)


# -- bags ------------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def good_bags(tmp_path_factory):
    """Return a good MCAP bag and a good sqlite3 bag (rosbags' Writer, as test_record_analyze)."""
    folder = tmp_path_factory.mktemp('good_bags')
    for storage in ('mcap', 'sqlite3'):
        write_run_bag(folder / storage, storage)
    return folder


def run_analyze(args):
    """Run the analyze CLI in process; return its exit code and stderr."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = analyze_cli.main([str(a) for a in args])
    return code, err.getvalue()


def draw_each_analysis_once(monkeypatch):
    """
    Make analyze's ``write_plots`` draw each distinct input once; return the draw counts.

    The plots are a function of the analysis and the units alone (drawing is most of a case's
    time), and most corruptions that still analyze leave the analysis as it was: an input
    equal, pickled byte for byte, to one drawn before gives the files of that drawing.
    """
    drawn, counts = {}, Counter()
    draw = analyze_cli.write_plots

    def once(analysis, out_dir, *units):
        key = hashlib.sha256(pickle.dumps((analysis, units))).digest()
        counts['drawn' if key not in drawn else 'equal to one drawn'] += 1
        if key not in drawn:
            drawn[key] = draw(analysis, out_dir, *units)
        return drawn[key]
    monkeypatch.setattr(analyze_cli, 'write_plots', once)
    return counts


def test_corrupt_bags_for_analyze(good_bags, tmp_path, monkeypatch):
    """Truncated, flipped, random and mislabelled bags: non-zero with one line, or a report."""
    outcomes = Counter()
    plots = draw_each_analysis_once(monkeypatch)

    @fuzz_settings(70)
    @given(st.sampled_from(['mcap', 'sqlite3']), st.booleans(),
           st.one_of(st.tuples(st.just('truncate'), st.floats(0.0, 0.999)),
                     st.tuples(st.just('flip'), st.lists(st.tuples(
                         st.floats(0.0, 0.999), st.integers(0, 255)), min_size=1,
                         max_size=30)),
                     st.tuples(st.just('random bytes'), st.binary(max_size=4000)),
                     st.tuples(st.just('metadata'), st.floats(0.0, 0.999)),
                     st.tuples(st.just('wrong suffix'), st.just(None))))
    def check(storage, whole_folder, corruption):
        case = tmp_path / 'case'
        shutil.rmtree(case, ignore_errors=True)
        shutil.copytree(good_bags / storage, case)
        store = next(p for p in case.iterdir() if p.suffix in ('.mcap', '.db3'))
        data = bytearray(store.read_bytes())
        kind, how = corruption
        if kind == 'truncate':
            data = data[:int(how * len(data))]
        elif kind == 'flip':
            for where, value in how:
                data[int(where * len(data))] = value
        elif kind == 'random bytes':
            data = bytearray(how)
        elif kind == 'metadata':
            meta = case / 'metadata.yaml'
            meta.write_bytes(meta.read_bytes()[:int(how * meta.stat().st_size)])
        store.write_bytes(bytes(data))
        if kind == 'wrong suffix':  # an sqlite3 file called .mcap, and the other way round
            store = store.rename(store.with_suffix('.db3' if store.suffix == '.mcap'
                                                   else '.mcap'))
        code, err = run_analyze([case if whole_folder else store, '--out', tmp_path / 'out'])
        assert 'Traceback' not in err
        if code != 0:
            assert code == 1 and len(err.strip().splitlines()) == 1, err
        outcomes[f"{kind}: {'refused' if code else 'analyzed'}"] += 1

    check()
    record('corrupt bags (analyze)', outcomes, 70)
    assert sum(v for k, v in outcomes.items() if 'refused' in k) > 30
    assert plots['drawn'] >= 2  # the good bag's analysis and at least one changed one


# -- over DDS --------------------------------------------------------------------------------

def random_message(rng):
    """Return a random Float64MultiArray as DDS can carry it (uint32 sizes)."""
    n_dims = int(rng.integers(0, 4))
    special = [M, N, M * N, N * N, 0, 2 ** 32 - 1]
    sizes = [int(rng.choice(special)) if rng.random() < 0.5 else int(rng.integers(0, 1400))
             for _ in range(2 * n_dims)]
    length = int(rng.choice([M, N, M * N, N * N])) if rng.random() < 0.5 \
        else int(rng.integers(0, 1400))
    data = rng.normal(size=length) * 10.0 ** rng.integers(-3, 300)
    data[rng.random(length) < 0.05] = rng.choice([np.nan, np.inf, -np.inf])
    offset = int(rng.integers(0, 3)) if rng.random() < 0.2 else 0
    return _message([(str(rng.choice(['sensor', 'actuator', 'row', ''])), sizes[2 * i],
                      sizes[2 * i + 1]) for i in range(n_dims)], offset, data)


def test_random_messages_over_dds(paper):
    """300 random messages on every subscribed topic of a running loop: it runs on, finite."""
    rng = np.random.default_rng(2024)
    world = RosHarness()
    try:
        world.add(DesignNode(context=world.context))
        controller = world.add(SvdControllerNode(context=world.context))
        answers = []  # what the controller itself sent (the probe's fuzz shares the topic)
        send = controller._pub_setpoints.publish
        controller._pub_setpoints.publish = lambda msg: (answers.append(msg), send(msg))
        plant = world.add(PlantSimNode(context=world.context, parameter_overrides=[
            Parameter('lockstep_timeout', value=0.2)]))
        topics = ['profile', 'actuator_positions', 'actuator_setpoints', 'design/U',
                  'design/V', 'design/sigma', 'design/modes']
        pubs = {t: world.probe.create_publisher(Float64MultiArray, t, LATCHED_QOS
                                                if t.startswith('design') else DATA_QOS)
                for t in topics}
        pubs['design/summary'] = world.probe.create_publisher(String, 'design/summary',
                                                              LATCHED_QOS)
        good = json.loads(summary_message(paper[1]).data)
        sent = Counter()
        world.spin_until(lambda: plant.sim.step_index >= 20)

        def burst():
            for _ in range(10):
                if sum(sent.values()) >= 300:
                    return
                topic = str(rng.choice(topics + ['design/summary']))
                if topic == 'design/summary':
                    text = json.dumps({**good, str(rng.choice(SUMMARY_KEYS)): 'x',
                                       'design_hash': str(rng.random())})
                    pubs[topic].publish(String(data=text if rng.random() < 0.5
                                               else text[:int(rng.integers(0, 50))]))
                else:
                    pubs[topic].publish(random_message(rng))
                sent[topic] += 1

        timer = world.probe.create_timer(0.01, burst)
        world.spin_until(lambda: sum(sent.values()) >= 300, 60.0)
        world.probe.destroy_timer(timer)
        step = plant.sim.step_index
        world.spin_until(lambda: plant.sim.step_index >= step + 30, 60.0)
        values = np.array([codec.from_msg(m, N) for m in answers])
        assert len(values) > 30 and np.all(np.isfinite(values))
        assert controller._profiles.count > 0 and controller._designs.count > 0
        assert plant.rejected_setpoints > 0
        assert controller.state in ('running',) or controller.state.startswith('holding')
    finally:
        world.close()
    outcomes = Counter({f'{topic}': count for topic, count in sent.items()})
    record('random messages over DDS', outcomes, 300)
