"""
Profile clean-up (issue 13, item 2) on profiles built here with known answers.

Reference values: the definitions of each padding applied by hand to a known profile (a line,
a quadratic), the spike-free profile the spikes were added to, linear interpolation of a line.
"""

from cd_core.profile_cleanup import ProfileCleanup
import numpy as np
import pytest

M = 100


def line():
    """Return the profile 0.3 + 0.01 i."""
    return 0.3 + 0.01 * np.arange(M)


def test_spikes_removed_and_nothing_else_touched():
    """Two one-lane spikes on a noisy wave are replaced; every other lane is unchanged."""
    base = 0.1 * np.sin(np.arange(M) / 7.0) + np.random.default_rng(2).normal(0, 0.005, M)
    spiky = base.copy()
    spiky[[20, 61]] += [1.0, -0.8]
    out = ProfileCleanup(spike_window=7, spike_threshold=5.0).apply(spiky)
    np.testing.assert_array_equal(np.flatnonzero(out.spikes), [20, 61])
    np.testing.assert_array_equal(np.delete(out.profile, [20, 61]), np.delete(base, [20, 61]))
    np.testing.assert_allclose(out.profile[[20, 61]], base[[20, 61]], atol=0.03)


def test_missing_lanes_filled_on_a_line_exactly_or_masked():
    """Missing lanes of a line are filled with the line (fill) or stay NaN (mask)."""
    y = line()
    y[[5, 6, 40]] = np.nan
    filled = ProfileCleanup(spike_window=0).apply(y)
    np.testing.assert_allclose(filled.profile, line(), atol=1e-15)
    np.testing.assert_array_equal(np.flatnonzero(filled.filled), [5, 6, 40])
    masked = ProfileCleanup(spike_window=0, missing='mask').apply(y)
    assert np.all(np.isnan(masked.profile[[5, 6, 40]]))


@pytest.mark.parametrize('padding', ['none', 'average', 'linear', 'reflection'])
def test_edge_paddings(padding):
    """Trimmed lanes get the padding's definition, computed here by hand."""
    y = 0.002 * (np.arange(M) - 30.0) ** 2
    out = ProfileCleanup(trim=4, spike_window=0, edge_padding=padding, edge_window=5).apply(y)
    left, right = out.profile[:4], out.profile[-4:]
    sheet = y[4:-4]
    if padding == 'none':
        assert np.all(np.isnan(left)) and np.all(np.isnan(right))
    elif padding == 'average':
        np.testing.assert_allclose(left, sheet[:5].mean(), rtol=1e-12)
        np.testing.assert_allclose(right, sheet[-5:].mean(), rtol=1e-12)
    elif padding == 'linear':
        slope, icept = np.polyfit(np.arange(4, 9), y[4:9], 1)
        np.testing.assert_allclose(left, icept + slope * np.arange(4), rtol=1e-10)
    else:
        np.testing.assert_allclose(left, sheet[4:0:-1], rtol=1e-12)
        np.testing.assert_allclose(right, sheet[-2:-6:-1], rtol=1e-12)
    np.testing.assert_array_equal(out.profile[4:-4], sheet)


def test_linear_padding_of_a_line_is_the_line():
    """Linear extrapolation of a line continues it into the trimmed lanes."""
    out = ProfileCleanup(trim=6, spike_window=0, edge_padding='linear').apply(line())
    np.testing.assert_allclose(out.profile, line(), atol=1e-12)


@pytest.mark.parametrize('settings, profile, reason', [
    ({'trim': 60}, np.zeros(M), 'too few'), ({'spike_window': 4}, np.zeros(M), 'odd'),
    ({'edge_padding': 'mirror'}, np.zeros(M), 'edge_padding'),
    ({}, np.full(M, np.nan), 'no valid lane'), ({}, np.zeros((2, 50)), '1-D')])
def test_bad_settings_and_profiles_are_refused(settings, profile, reason):
    """Settings that do not fit and profiles with nothing usable raise with the reason."""
    with pytest.raises(ValueError, match=reason):
        ProfileCleanup(**settings).apply(profile)
