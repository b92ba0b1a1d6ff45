"""
Identification of data no project code simulated: a continuous-time machine written here.

The machine: 64 zones over 400 lanes, the sheet narrower than the scan so that the edge zones
act 1.5 zone spacings inside where a uniform mapping over the scan puts them, with bow and
shrinkage between; a difference-of-Gaussians response (not the damped cosine the package fits);
an uneven gain profile; a first-order lag with a dead time of 4.35 samples. It is integrated in
continuous time on a grid of T / 20, exactly for the actuator input held between samples,
and sampled at t_k = k T with white measurement noise (5 % of a bump's peak response). The
excitation is a PRBS on 8 interleaved combs, generated here. Nothing of the package simulates,
maps or shapes the data; ``identify`` reads it from a bag without a prior.
"""

import math

from cd_control.launch.identify import main as identify_main
from cd_core.model import load_model
from cd_identify.data import ExperimentData
from cd_identify.identify import identify, IdentifyOptions
import numpy as np
import pytest
from test_bump_test import write_bag
import yaml

T_S = 20.0
N_ZONES, N_LANES = 64, 400
THETA_S, TAU_S = 87.0, 55.0
#: Grid of the continuous-time integration: T / 20 = 1 s (every dead time here lies on it).
SUBSTEPS = 20
SCAN_SPACING = N_LANES / N_ZONES
#: Edge zones 1.5 spacings inside the uniform-over-the-scan centres (2.625 and 396.375).
FIRST_CENTRE = (SCAN_SPACING - 1.0) / 2.0 + 1.5 * SCAN_SPACING
LAST_CENTRE = N_LANES - 1.0 - FIRST_CENTRE
BOW_LANES, SHRINK_LANES = 2.0, 3.0


def true_centres():
    """Return the zones' centres: the edges, a bow and a cubic shrinkage term (lanes)."""
    s = np.arange(N_ZONES) / (N_ZONES - 1.0)
    return (FIRST_CENTRE + (LAST_CENTRE - FIRST_CENTRE) * s + BOW_LANES * 4.0 * s * (1.0 - s)
            + SHRINK_LANES * 6.0 * math.sqrt(3.0) * s * (1.0 - s) * (1.0 - 2.0 * s))


def true_gain_matrix(centres=None, gains=None):
    """Return G (lanes x zones): a difference of Gaussians at each centre, uneven gains."""
    centres = true_centres() if centres is None else centres
    x = np.arange(N_LANES)[:, None] - centres[None, :]
    shape = np.exp(-0.5 * (x / 3.5) ** 2) - 0.3 * np.exp(-0.5 * (x / 8.0) ** 2)
    if gains is None:
        gains = 0.8 * (1.0 + 0.2 * np.cos(np.linspace(0.0, 4.0, N_ZONES)))
    return shape * gains[None, :]


def prbs_inputs(rng, n_samples, combs=8, bit_samples=3, pre=5, settle=30):
    """Return u (samples x zones): +/-1 PRBS per comb of every 8th zone, at rest around it."""
    u = np.zeros((pre + n_samples + settle, N_ZONES))
    for comb in range(combs):
        bits = rng.choice([-1.0, 1.0], size=-(-n_samples // bit_samples))
        u[pre:pre + n_samples, comb::combs] = np.repeat(bits, bit_samples)[:n_samples, None]
    return u


def continuous_response(u, theta_s, tau_s):
    """
    Return x(t_k), tau x' = -x + u(t - theta), u held over [t_k, t_k+1), x(0) = 0.

    Integrated on a grid of T / SUBSTEPS: the delayed input is constant on each grid step, so
    the exponential update is exact there.
    """
    dt = T_S / SUBSTEPS
    delay = int(round(theta_s / dt))
    fine = np.repeat(u, SUBSTEPS, axis=0)
    delayed = np.vstack([np.zeros((delay, u.shape[1])), fine])[:fine.shape[0]]
    decay = math.exp(-dt / tau_s)
    x = np.zeros(u.shape[1])
    out = np.zeros_like(u)
    for i in range(fine.shape[0]):
        if i % SUBSTEPS == 0:
            out[i // SUBSTEPS] = x
        x = decay * x + (1.0 - decay) * delayed[i]
    return out


def bump_test(g, seed=11):
    """Return (u, y) of a PRBS test on the machine G, noise 5 % of the peak response."""
    rng = np.random.default_rng(seed)
    u = prbs_inputs(rng, 240)
    base = 50.0 + rng.normal(0.0, 0.3, N_LANES)  # a fixed profile the bumps ride on
    noise = 0.05 * float(np.max(np.abs(g)))
    measured = rng.normal(0.0, noise, (u.shape[0], N_LANES))
    y = continuous_response(u, THETA_S, TAU_S) @ g.T + base + measured
    return u + 40.0, y


@pytest.fixture(scope='module')
def single_beam(tmp_path_factory):
    """Identify the machine from a bag without a prior; return the truth and the model."""
    g = true_gain_matrix()
    u, y = bump_test(g)
    folder = tmp_path_factory.mktemp('independent')
    write_bag(folder / 'bag', list(y), list(u))
    out = folder / 'model.yaml'
    assert identify_main([str(folder / 'bag'), '--out', str(out), '--sample-time', '20',
                          '--response', 'table', '--no-plots']) == 0
    return g, load_model(out), yaml.safe_load(out.read_text())


def test_single_beam_without_prior(single_beam):
    """
    P, dead time, tau and centres of the machine, identified from the bag with no prior.

    Measured: P error 1.06 % (Frobenius; most of it the model file's linear interpolation of
    the response table between lanes), dead time 0.050 s off (0.25 % of a sample), tau 0.18 %,
    centres 0.0027 lane RMS. Tolerances: P the 2 % asked (5x would be looser), the others 5x.
    """
    g, model, content = single_beam
    p_error = np.linalg.norm(model.interaction_matrix() - g) / np.linalg.norm(g)
    centres_rms = np.sqrt(np.mean((model.actuator_centres - true_centres()) ** 2))
    assert p_error < 0.02
    assert model.theta_s == pytest.approx(THETA_S, abs=0.25)
    assert model.tau_s == pytest.approx(TAU_S, rel=0.01)
    assert centres_rms < 0.015
    assert content['actuator_centres']['rule'] == 'shrinkage'  # bow and shrinkage found


def test_crooked_and_dead_zones_give_a_list_mapping():
    """
    A zone 3 lanes off the smooth mapping and a dead zone: a per-zone list, the dead zone said.

    No smooth mapping passes through the crooked zone, so the measured centres are kept as a
    list; the dead zone's comb shows one peak fewer than its zones, its centre is interpolated
    from its neighbours. Measured: the crooked zone's centre 0.008 lane off, the dead zone's
    0.0023 lane off the truth (the true mapping is smooth there); tolerances 5x.
    """
    centres = true_centres()
    centres[20] += 3.0
    gains = np.full(N_ZONES, 0.8)
    gains[44] = 0.0
    u, y = bump_test(true_gain_matrix(centres, gains), seed=4)
    ident = identify(ExperimentData(y, u, T_S), IdentifyOptions(response='table'))
    assert ident.mapping.kind == 'list'
    assert ident.mapping.centres[20] == pytest.approx(centres[20], abs=0.04)
    assert ident.mapping.centres[44] == pytest.approx(centres[44], abs=0.012)
    assert ident.spatial.weak == [44]
    assert any('peaks for 8 actuators' in note for note in ident.notes)


#: A 2-beam x 2-measurement machine: per pair (bins, mapping first/last/bow/shrink, widths,
#: gain, theta, tau); the caliper does not respond to the water sprays.
BEAMS = {'steam': 40, 'water': 24}
MEASUREMENTS = {'moisture': 240, 'caliper': 160}
PAIRS = {('moisture', 'steam'): ((6.0, 233.0, 1.5, 2.0), (2.2, 5.0), -0.6, 47.0, 40.0),
         ('moisture', 'water'): ((9.0, 230.0, -1.0, 1.0), (3.5, 8.0), 0.9, 33.0, 25.0),
         ('caliper', 'steam'): ((4.0, 155.0, 1.0, -1.5), (1.8, 4.0), -0.4, 66.0, 60.0)}


def pair_block(bins, zones, truth):
    """Return a pair's block: a difference of Gaussians at its shrinkage-mapped centres."""
    (first, last, bow, shrink), (narrow, wide), gain = truth[:3]
    s = np.arange(zones) / (zones - 1.0)
    centres = (first + (last - first) * s + bow * 4.0 * s * (1.0 - s)
               + shrink * 6.0 * math.sqrt(3.0) * s * (1.0 - s) * (1.0 - 2.0 * s))
    x = np.arange(bins)[:, None] - centres[None, :]
    return gain * (np.exp(-0.5 * (x / narrow) ** 2) - 0.3 * np.exp(-0.5 * (x / wide) ** 2))


def two_beam_test(seed=21):
    """Return (inputs, profiles) per beam and measurement: each beam's PRBS test in turn."""
    rng = np.random.default_rng(seed)
    runs, settle = 180, 40
    inputs = {}
    for i, (beam, zones) in enumerate(BEAMS.items()):
        u = np.zeros((5 + 2 * (runs + settle), zones))
        start = 5 + i * (runs + settle)
        for comb in range(6):
            bits = rng.choice([-1.0, 1.0], size=runs // 3)
            u[start:start + runs, comb::6] = np.repeat(bits, 3)[:, None]
        inputs[beam] = u + 50.0
    profiles = {}
    for meas, bins in MEASUREMENTS.items():
        y = np.zeros((inputs['steam'].shape[0], bins))
        for beam, zones in BEAMS.items():
            if (meas, beam) in PAIRS:
                truth = PAIRS[meas, beam]
                y += continuous_response(inputs[beam] - 50.0, truth[3], truth[4]) @ pair_block(
                    bins, zones, truth).T
        peak = max(abs(PAIRS[p][2]) for p in PAIRS if p[0] == meas) * 0.7
        profiles[meas] = y + 10.0 + rng.normal(0.0, 0.05 * peak, y.shape)
    return inputs, profiles


def assert_pairs_identified(model):
    """Every present pair's block within 5 %, dead time within 0.08 s, tau within 1 %."""
    for (meas, beam), truth in PAIRS.items():
        block = pair_block(MEASUREMENTS[meas], BEAMS[beam], truth)
        pair = model.pair(meas, beam)
        error = np.linalg.norm(pair.block - block) / np.linalg.norm(block)
        assert error < 0.05
        assert pair.theta_s == pytest.approx(truth[3], abs=0.08)
        assert pair.tau_s == pytest.approx(truth[4], rel=0.01)


def test_two_beams_two_measurements_every_pair():
    """
    Blocks within 5 %, the absent pair none, dead times and time constants per pair.

    Measured: block errors 2.5 %, 1.1 %, 3.6 % (Frobenius; the narrow responses lose most to
    the model file's linear interpolation of the table between bins), dead times within 0.016 s,
    time constants within 0.2 %. Tolerances: the 5 % asked for the blocks, 5x for the rest.
    """
    from cd_core.model import model_from_dict
    from cd_identify.multi import identify_beams
    inputs, profiles = two_beam_test()
    result = identify_beams(profiles, inputs, T_S, IdentifyOptions(response='table'))
    model = model_from_dict(result.model_dict())
    assert result.pair('caliper', 'water').ident is None
    assert 'no response above the noise' in result.pair('caliper', 'water').reason
    assert not np.any(model.pair('caliper', 'water').block)
    assert_pairs_identified(model)


def write_two_beam_bag(path, inputs, profiles):
    """
    Write the test's record as a rosbag2 (MCAP) with rosbags alone, as another tool would.

    Topics ``/profile/<measurement>`` and ``/actuator_setpoints/<beam>``
    (std_msgs/Float64MultiArray, one per 20 s; a setpoint 1 ms after the profile it answers).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    array, layout = store.types['std_msgs/msg/Float64MultiArray'], \
        store.types['std_msgs/msg/MultiArrayLayout']

    def raw(values):
        msg = array(layout=layout(dim=[], data_offset=0), data=np.asarray(values, float))
        return store.serialize_cdr(msg, 'std_msgs/msg/Float64MultiArray')
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        topics = {f'/profile/{m}': v for m, v in profiles.items()}
        topics.update({f'/actuator_setpoints/{b}': v for b, v in inputs.items()})
        conns = {t: writer.add_connection(t, 'std_msgs/msg/Float64MultiArray', typestore=store)
                 for t in topics}
        for k in range(len(profiles['moisture'])):
            for topic, values in topics.items():
                stamp = k * 20 * 10 ** 9 + (10 ** 6 if 'setpoints' in topic else 0)
                writer.write(conns[topic], stamp, raw(values[k]))


def test_two_beam_bag_through_identify(tmp_path, capsys):
    """
    The executable on a bag no project code wrote: the multi-beam file, the absent pair.

    The record of the test above, through the bag: the same figures, the same tolerances.
    """
    inputs, profiles = two_beam_test()
    write_two_beam_bag(tmp_path / 'bag', inputs, profiles)
    out = tmp_path / 'model.yaml'
    assert identify_main([str(tmp_path / 'bag'), '--out', str(out), '--response',
                          'table']) == 0
    content = yaml.safe_load(out.read_text())
    model = load_model(out)
    assert [b['name'] for b in content['beams']] == ['steam', 'water']
    assert model.pair('caliper', 'water').response is None
    assert_pairs_identified(model)
    assert 'caliper/water: response none' in capsys.readouterr().out
