"""The paper-machine model against eq. (41)-(44) and the model note."""

from cd_core.model import load_model, model_from_dict, ModelError, paper_response
import numpy as np
import pytest


@pytest.fixture(scope='module')
def paper():
    """Return the default paper machine."""
    return load_model('paper_machine')


def test_response_coefficients():
    """c_0 = 1, c_10 = -0.322, c_11 = -0.2456 (model note, eq. 43), zero beyond k = 38."""
    c = paper_response(np.array([0.0, 10.0, 11.0, 39.0, 100.0]))
    np.testing.assert_allclose(c[:3], [1.0, -0.322, -0.2456], atol=1e-4)
    assert c[3] == 0.0 and c[4] == 0.0


def test_interaction_matrix_shape_and_centres(paper):
    """P_CD is 650 x 130 and column j peaks at row 5 j + 2 (model note)."""
    p = paper.interaction_matrix()
    assert p.shape == (650, 130)
    np.testing.assert_array_equal(np.argmax(p, axis=0), 5 * np.arange(130) + 2)


def test_response_is_symmetric_and_rule(paper):
    """C[r, j] = c_|r - 5j - 2| for an interior actuator, symmetric about its centre."""
    c = paper.response_matrix()
    j = 60
    centre = 5 * j + 2
    k = np.arange(39)
    np.testing.assert_allclose(c[centre + k, j], paper_response(k), rtol=0, atol=1e-15)
    np.testing.assert_allclose(c[centre - k, j], c[centre + k, j], rtol=0, atol=1e-15)


def test_gain_profile(paper):
    """Lambda_G: symmetric, about 0.30 at the edges, eq. (44) at i = 10, 1 in the middle."""
    g = paper.gains
    np.testing.assert_allclose(g, g[::-1], atol=1e-15)
    # eq. (44) first piece at i = 1 and i = 10 (1-based)
    np.testing.assert_allclose(g[0], 7.4167e-4 - 2.1971e-3 + 0.3015, rtol=1e-12)
    # The note says "0.367 at i = 10", but its own legible quadratic gives 0.3537 there:
    # the formula is what the seed shows, so the formula is the reference.
    np.testing.assert_allclose(g[9], 7.4167e-2 - 2.1971e-2 + 0.3015, rtol=1e-12)
    np.testing.assert_allclose(g[43:87], 1.0, atol=0)
    assert np.all(np.diff(g[:65]) >= 0)


def test_singular_values_match_the_note(paper):
    """About a dozen singular values below epsilon = 0.12, condition number near 100 (note)."""
    s = np.linalg.svd(paper.interaction_matrix(), compute_uv=False)
    assert 8 <= np.sum(s <= 0.12) <= 16
    assert 50 < s[0] / s[-1] < 200


def test_film_extruder_is_square_and_symmetric():
    """The second shipped model keeps the code general: square and symmetric."""
    ext = load_model('film_extruder_50')
    p = ext.interaction_matrix()
    assert p.shape == (50, 50)
    np.testing.assert_allclose(p, p.T, atol=1e-15)


def test_non_uniform_centres_and_bad_models():
    """A list of centres (shrinkage) works; broken descriptions say what is wrong."""
    cfg = {'n_actuators': 3, 'n_lanes': 10, 'dynamics': {'theta_s': 10, 'tau_s': 5},
           'actuator_centres': {'rule': 'list', 'centres': [1.0, 4.5, 8.0]},
           'response': {'shape': 'table', 'coefficients': [1.0, 0.5]}}
    p = model_from_dict(cfg).interaction_matrix()
    np.testing.assert_allclose(p[4, 1], 0.75)  # half a lane off the centre: c(0.5)
    with pytest.raises(ModelError, match='2 centres for 3'):
        model_from_dict({**cfg, 'actuator_centres': {'rule': 'list', 'centres': [1, 2]}})
    with pytest.raises(ModelError, match='dynamics'):
        model_from_dict({k: v for k, v in cfg.items() if k != 'dynamics'})
    with pytest.raises(ModelError, match='neither a file'):
        load_model('no_such_machine')
