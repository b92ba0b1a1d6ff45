"""Tests of the economy SVD of P_CD and its epsilon mask (seed eq. 2, section 3.3 and 5.2)."""

from cd_core.model import load_model
from cd_design.svd import plant_svd
import numpy as np
import pytest


@pytest.fixture(scope='module')
def paper_p():
    """Return P_CD of the paper machine (650 x 130, eq. 41-44)."""
    return load_model('paper_machine').interaction_matrix()


def _check_svd(p, svd):
    m, n = p.shape
    r = min(m, n)
    assert svd.u.shape == (m, r) and svd.v.shape == (n, r) and svd.sigma.shape == (r,)
    # Orthonormal columns and exact reconstruction: round-off level for float64.
    np.testing.assert_allclose(svd.u.T @ svd.u, np.eye(r), atol=1e-12)
    np.testing.assert_allclose(svd.v.T @ svd.v, np.eye(r), atol=1e-12)
    np.testing.assert_allclose(svd.reconstruct(), p, rtol=0, atol=1e-10)
    assert np.all(np.diff(svd.sigma) <= 0) and np.all(svd.sigma >= 0)


def test_paper_machine_decomposition(paper_p):
    """Check U S V^T = P_CD to 1e-10 and orthonormal U, V for the 650 x 130 machine."""
    svd = plant_svd(paper_p)
    _check_svd(paper_p, svd)
    assert svd.shape == (650, 130)


def test_paper_epsilon_mask(paper_p):
    """Check epsilon = 0.12 (section 5.2) controls exactly the modes with sigma > 0.12."""
    # Reference: an independent plain numpy SVD of the same matrix.
    reference = np.linalg.svd(np.array(paper_p), compute_uv=False)
    expected = int(np.count_nonzero(reference > 0.12))
    svd = plant_svd(paper_p)
    mask = svd.controlled(0.12)
    assert mask.sum() == expected == 118  # 118 with the reconstructed gains of eq. (44)
    assert np.all(svd.sigma[mask] > 0.12) and np.all(svd.sigma[~mask] <= 0.12)
    assert mask[:expected].all() and not mask[expected:].any()
    np.testing.assert_allclose(svd.sigma, reference, rtol=1e-12, atol=1e-13)


def test_determinism_bitwise(paper_p):
    """Check two decompositions are bitwise identical (the design hash depends on it)."""
    first, second = plant_svd(paper_p), plant_svd(np.array(paper_p))
    for a, b in ((first.u, second.u), (first.v, second.v), (first.sigma, second.sigma)):
        assert a.tobytes() == b.tobytes()


def test_sign_convention(paper_p):
    """Check the first near-peak entry of each V column is positive (module docstring)."""
    svd = plant_svd(paper_p)
    mag = np.abs(svd.v)
    first = np.argmax(mag >= (1 - 1e-8) * mag.max(axis=0), axis=0)
    assert np.all(svd.v[first, np.arange(svd.v.shape[1])] > 0)
    # Flipping the input's sign flips U only: V's sign is fixed by the convention.
    flipped = plant_svd(-np.array(paper_p))
    np.testing.assert_allclose(flipped.v, svd.v, atol=1e-12)
    np.testing.assert_allclose(flipped.u, -svd.u, atol=1e-12)


@pytest.mark.parametrize('shape', [(12, 5), (5, 12)])
def test_non_square(shape):
    """Check tall and wide plants give economy factors, never an m x m U."""
    p = np.random.default_rng(1).standard_normal(shape)
    svd = plant_svd(p)
    _check_svd(p, svd)
    assert svd.n_controlled(0.0) == 5


def test_rank_deficient():
    """Check a rank-3 12 x 8 plant: three modes controlled even with epsilon = 0."""
    rng = np.random.default_rng(2)
    p = rng.standard_normal((12, 3)) @ rng.standard_normal((3, 8))
    svd = plant_svd(p)
    _check_svd(p, svd)
    assert svd.n_controlled(0.0) == 3  # round-off singular values are never controlled
    assert np.all(svd.sigma[3:] <= svd.rank_tolerance)


def test_bad_input():
    """Check NaN plants, 1-D input and negative epsilon are refused."""
    with pytest.raises(ValueError, match='NaN'):
        plant_svd(np.array([[1.0, np.nan]]))
    with pytest.raises(ValueError, match='2-D'):
        plant_svd(np.ones(3))
    with pytest.raises(ValueError, match='epsilon'):
        plant_svd(np.eye(2)).controlled(-1.0)
