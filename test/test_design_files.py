"""Tests of design.npz / design.yaml writing, loading and corruption handling."""

import json

from cd_core.model import load_model
from cd_design.design import compute_design
from cd_design.design_files import DESIGN_FORMAT_VERSION, DesignFileError, load_design
from cd_design.design_files import save_design
import numpy as np
import pytest
import yaml

_ARRAYS = ('u', 'v', 'sigma', 'controlled', 'omega_rad_s', 'mu', 'mu_rs', 'd_scales')


@pytest.fixture(scope='module')
def design():
    """Return an IMC-PID design of the paper machine at lambda = 400 s."""
    return compute_design(load_model('paper_machine'), {'method': 'imc_pid', 'lambda': 400.0})


@pytest.fixture()
def saved(design, tmp_path):
    """Return the folder of a freshly saved design."""
    save_design(design, tmp_path / 'out')
    return tmp_path / 'out'


def _rewrite(npz_path, **changes):
    """Rewrite an npz with some arrays replaced (or removed when given None)."""
    with np.load(npz_path, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files}
    for key, value in changes.items():
        if value is None:
            arrays.pop(key)
        else:
            arrays[key] = value
    with open(npz_path, 'wb') as handle:
        np.savez(handle, **arrays)


def test_round_trip(design, saved):
    """Check every matrix, the bank, the summary and the hash survive save and load."""
    loaded = load_design(saved)
    for key in _ARRAYS:
        assert np.array_equal(getattr(loaded, key), getattr(design, key)), key
    assert np.array_equal(loaded.modes.to_rows(), design.modes.to_rows())
    assert loaded.summary() == design.summary()
    assert json.loads(json.dumps(loaded.summary().to_dict())) == design.summary().to_dict()
    assert loaded.weights == design.weights
    for name in ('design.npz', 'design.yaml'):  # each path form loads the same design
        assert load_design(saved / name).design_hash == design.design_hash


def test_yaml_is_readable_summary(design, saved):
    """Check design.yaml holds the summary a person reads, with versions and format."""
    doc = yaml.safe_load((saved / 'design.yaml').read_text())
    assert doc['format_version'] == DESIGN_FORMAT_VERSION
    assert doc['package_version'] == '0.1.0'
    assert doc['lambda_s'] == 400.0 and doc['lambda_min'] == pytest.approx(400.0 / 60)
    assert doc['n_controlled'] == 118 and doc['method'] == 'imc_pid'
    assert set(doc['versions']) >= {'numpy', 'scipy', 'control'}
    assert doc['design_hash'] == design.design_hash


def test_design_is_deterministic(design):
    """Check two computations of the same design are bitwise equal (same hash)."""
    again = compute_design(load_model('paper_machine'), {'method': 'imc_pid', 'lambda': 400.0})
    assert again.design_hash == design.design_hash
    assert again.u.tobytes() == design.u.tobytes()


def test_missing_file(tmp_path):
    """Check a missing design names the missing file."""
    with pytest.raises(DesignFileError, match='does not exist'):
        load_design(tmp_path / 'nowhere')


def test_truncated_npz(saved):
    """Check a truncated npz is reported as truncated or corrupt."""
    path = saved / 'design.npz'
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])
    with pytest.raises(DesignFileError, match='truncated or corrupt'):
        load_design(saved)


def test_garbage_npz(saved):
    """Check a file that is not an npz at all is reported as corrupt."""
    (saved / 'design.npz').write_bytes(b'not a zip file at all')
    with pytest.raises(DesignFileError, match='truncated or corrupt'):
        load_design(saved)


def test_wrong_shape(design, saved):
    """Check a wrong-shaped array is named with its shape."""
    _rewrite(saved / 'design.npz', sigma=design.sigma[:-1].copy())
    with pytest.raises(DesignFileError, match=r'sigma has shape \(129,\)'):
        load_design(saved)


def test_nan(design, saved):
    """Check NaN in an array is named."""
    bad = design.mu.copy()
    bad[3] = np.nan
    _rewrite(saved / 'design.npz', mu=bad)
    with pytest.raises(DesignFileError, match='mu has NaN'):
        load_design(saved)


def test_unknown_format_version(saved):
    """Check an unknown format version is refused with both versions named."""
    _rewrite(saved / 'design.npz', format_version=np.array(99))
    with pytest.raises(DesignFileError, match='format version 99 is unknown'):
        load_design(saved)


def test_missing_array(saved):
    """Check a missing array is named."""
    _rewrite(saved / 'design.npz', v=None)
    with pytest.raises(DesignFileError, match='lacks v'):
        load_design(saved)


def test_edited_content_fails_the_hash(design, saved):
    """Check an edited but well-formed matrix is caught by the design hash."""
    _rewrite(saved / 'design.npz', sigma=design.sigma * 1.01)
    with pytest.raises(DesignFileError, match='design_hash'):
        load_design(saved)


def test_yaml_from_another_design(saved):
    """Check a design.yaml that does not belong to the npz beside it is refused."""
    path = saved / 'design.yaml'
    doc = yaml.safe_load(path.read_text())
    doc['design_hash'] = '0' * 64
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(DesignFileError, match='does not describe'):
        load_design(saved)


def test_a_stacked_design_keeps_its_delays_and_its_hash_covers_them(tmp_path):
    """The coater at T = 15 s: the blade's 2-sample delay survives the files and is hashed."""
    from dataclasses import replace
    from cd_design.design import design_hash
    from cd_design.stacked import stacked_design
    design, _ = stacked_design(load_model('coater_two_dead_times'), {'sample_time': 15.0})
    save_design(design, tmp_path)
    loaded = load_design(tmp_path)
    assert loaded.design_hash == design.design_hash
    for key in ('beam_delay_samples', 'measurement_delay_samples', 'input_scale',
                'output_scale'):
        np.testing.assert_array_equal(loaded.extras[key], design.extras[key])
    np.testing.assert_array_equal(loaded.extras['beam_delay_samples'], [2.0, 0.0])
    doc = yaml.safe_load((tmp_path / 'design.yaml').read_text())
    assert doc['delays'] == {'beam_delay_samples': [2, 0], 'measurement_delay_samples': [0, 0]}
    assert (doc['theta_s'], doc['tau_s']) == (60.0, 40.0)
    other = replace(design, extras={**design.extras,
                                    'beam_delay_samples': np.array([0.0, 0.0])})
    assert design_hash(other) != design.design_hash
    _rewrite(tmp_path / 'design.npz', extra_beam_delay_samples=np.array([1.0, 0.0]))
    with pytest.raises(DesignFileError, match='design_hash'):
        load_design(tmp_path)
