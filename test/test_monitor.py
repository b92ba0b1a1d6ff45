"""
The CD performance monitor's figures, each against an independent computation.

Synthetic profiles with a known make-up: an MD/CD/residual split built to order, cosines at
known spatial frequencies, a picket fence, a CUSUM written out as its textbook recursion, and
the model-mismatch indicator on the package's own simulator (a perfect model) and on a plant
with 1.5 times the model's gain.
"""

import math

from cd_control.monitor import figures as monitor
from cd_core.fopdt import SampledFopdt
from cd_core.metrics import best_achievable, two_sigma
from cd_core.model import load_model
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest
from scipy import stats


def test_variance_split_recovers_a_known_md_cd_residual_make_up():
    """Scans = 5 + md_k + cd_j + e_kj (zero-mean parts, e double-centred): each variance back."""
    rng = np.random.default_rng(1)
    md = rng.normal(0.0, 0.3, 40)
    md -= md.mean()
    cd = np.sin(np.linspace(0.0, 6.0, 120)) * 0.2
    cd -= cd.mean()
    e = rng.normal(0.0, 0.05, (40, 120))
    e = e - e.mean(axis=1, keepdims=True) - e.mean(axis=0, keepdims=True) + e.mean()
    split = monitor.variance_split(5.0 + md[:, None] + cd[None, :] + e)
    assert split.md == pytest.approx(np.mean(md ** 2), rel=1e-12)
    assert split.cd == pytest.approx(np.mean(cd ** 2), rel=1e-12)
    assert split.residual == pytest.approx(np.mean(e ** 2), rel=1e-12)
    assert split.total == pytest.approx(split.md + split.cd + split.residual, rel=1e-12)
    assert split.cd_2sigma == pytest.approx(two_sigma(cd), rel=1e-12)


def test_spectrum_of_two_cosines_and_its_split_at_the_cutoff():
    """Cosines of amplitude a at bins k/m have power a^2/2; the cut-off from U splits them."""
    m = 200
    lanes = np.arange(m)
    low, high = 0.3 * np.cos(2 * np.pi * 4 * lanes / m), 0.1 * np.cos(2 * np.pi * 40 * lanes / m)
    freqs, power = monitor.spatial_spectrum(1.0 + low + high)
    assert power[4] == pytest.approx(0.3 ** 2 / 2, rel=1e-12)
    assert power[40] == pytest.approx(0.1 ** 2 / 2, rel=1e-12)
    assert power.sum() == pytest.approx(np.var(low + high), rel=1e-12)  # Parseval
    assert freqs[40] == pytest.approx(40 / m)
    # Orthonormal cosine columns at 1..10 cycles, controlled up to 6: cut-off 6/m.
    u = np.column_stack([np.cos(2 * np.pi * k * lanes / m) for k in range(1, 11)])
    u /= np.linalg.norm(u, axis=0)
    controlled = np.arange(1, 11) <= 6
    cutoff = monitor.controllable_cutoff(u, controlled)
    assert cutoff == pytest.approx(6 / m, rel=1e-12)
    below, above = monitor.spectrum_split(low + high, cutoff)
    assert below == pytest.approx(0.3 ** 2 / 2, rel=1e-12)
    assert above == pytest.approx(0.1 ** 2 / 2, rel=1e-12)
    inside, outside = monitor.reachable_split(low + high, u[:, controlled])
    assert inside == pytest.approx(0.3 ** 2 / 2, rel=1e-10)
    assert outside == pytest.approx(np.var(best_achievable(low + high, u[:, controlled])),
                                    rel=1e-12)
    assert math.isnan(monitor.controllable_cutoff(u, np.zeros(10, bool)))


def test_picketing_index_of_a_fence_a_ramp_and_a_constant():
    """Alternating +-a: (n - 2)/n; a straight ramp: 0; a constant: 0."""
    n = 130
    fence = 0.4 * (-1.0) ** np.arange(n)
    assert monitor.picketing_index(fence) == pytest.approx((n - 2) / n, rel=1e-12)
    assert monitor.picketing_index(np.linspace(-1, 1, n)) == pytest.approx(0.0, abs=1e-20)
    assert monitor.picketing_index(np.full(n, 0.3)) == 0.0


def test_cusum_follows_the_textbook_recursion_and_alarms_on_a_shift():
    """Baseline 1 +- 0.1 alternating, steady, then +0.2: alarm on the 4th shifted sample."""
    values = np.concatenate([1.0 + 0.1 * (-1.0) ** np.arange(60), np.full(40, 1.2)])
    cusum = monitor.Cusum(baseline_samples=30, k_sigma=0.5, h_sigma=5.0)
    alarms = [cusum.update(v) for v in values]
    mu, s = np.mean(values[:30]), np.std(values[:30], ddof=1)
    total, first = 0.0, None
    for k in range(30, values.size):  # the recursion as Montgomery writes it
        total = max(0.0, total + values[k] - mu - 0.5 * s)
        if first is None and total > 5.0 * s:
            first = k
    # By hand: s = 0.1 sqrt(30/29); each shifted sample adds 0.2 - s/2 = 0.149 > 5 s / 4.
    assert first == 63
    assert alarms.index(True) == first and not any(alarms[:63])
    assert cusum.mean == pytest.approx(1.0, abs=1e-15)
    assert cusum.sigma == pytest.approx(0.1 * math.sqrt(30 / 29), rel=1e-12)


def test_cusum_baseline_waits_for_the_start_up_transient_to_settle():
    """
    Decaying start-up, plateau, then a two-deviation shift: alarmed after settling.

    The scan 2-sigma of a loop removing a streak falls like 0.28 exp(-k / 15) onto a plateau of
    0.01 +- 0.001 (seeded white noise); from scan 300 it is 0.002 higher. With a baseline of the
    first 30 scans (``settle_t = inf``) the mean is inflated more than 4 times and the shift
    is never alarmed. The settled baseline is the plateau's mean (computed here from the
    generated plateau) within 10 %, taken after the transient has fallen below the noise
    (0.28 exp(-k / 15) < 0.001 from k = 85), and the shift is alarmed within 10 scans.
    """
    rng = np.random.default_rng(4)
    k = np.arange(400)
    plateau = 0.01 + 0.001 * rng.standard_normal(k.size)
    values = 0.28 * np.exp(-k / 15.0) + plateau + np.where(k >= 300, 0.002, 0.0)
    settled = monitor.Cusum(baseline_samples=30)
    first_window = monitor.Cusum(baseline_samples=30, settle_t=math.inf)
    alarms, settled_at = [], None
    for index, value in enumerate(values):
        alarms.append(settled.update(value))
        if settled_at is None and settled.settled:
            settled_at = index
    stale_alarms = [first_window.update(v) for v in values]
    assert first_window.mean > 4.0 * 0.01 and not any(stale_alarms)
    assert settled_at is not None and settled_at >= 85
    assert settled.mean == pytest.approx(np.mean(plateau[100:300]), rel=0.10)
    assert not any(alarms[:300]) and 300 <= alarms.index(True) < 310


def test_cusum_settling_test_passes_stationary_windows_at_its_nominal_rate():
    """
    White noise: the first window settles in about 95 % of cases (|t| <= 2, t law).

    For Gaussian samples the two-half statistic is close to a t variable with 28 degrees of
    freedom, so P(|t| <= 2) = 0.944 (scipy.stats.t); 400 seeded sequences give that rate
    within its binomial spread (sd 0.011).
    """
    passed = 0
    for seed in range(400):
        values = 1.0 + 0.05 * np.random.default_rng(seed).standard_normal(30)
        cusum = monitor.Cusum(baseline_samples=30)
        for v in values:
            cusum.update(v)
        passed += cusum.settled
        if cusum.settled:
            assert cusum.mean == pytest.approx(np.mean(values), rel=1e-12)
    expected = stats.t.cdf(2.0, 28) - stats.t.cdf(-2.0, 28)
    assert passed / 400 == pytest.approx(expected, abs=0.04)


def _run_plant(sim, moves):
    """Yield (positions applied over a sample, profile at its end) as plant_sim publishes."""
    yield sim.actuator_positions.copy(), sim.profile()
    for u in moves:
        applied = sim.step(u)
        yield applied, sim.profile()


def test_model_mismatch_is_zero_on_the_simulator_of_the_same_model():
    """The package's simulator (nominal plant, streak) against the design's own U, sigma, V."""
    model = load_model('paper_machine')
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=20.0))
    u, sigma, vt = np.linalg.svd(model.interaction_matrix(), full_matrices=False)
    mismatch = monitor.ModelMismatch(u, vt.T, sigma, sigma > 0.12,
                                     SampledFopdt(math.exp(-20.0 / model.tau_s), 6), window=40)
    rng = np.random.default_rng(3)
    for positions, profile in _run_plant(sim, rng.normal(0, 0.05, (60, 130)).cumsum(axis=0)):
        mismatch.update(positions, profile)
    figures = mismatch.figures()
    assert figures['samples'] == 40
    assert figures['mismatch'] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(figures['gain_ratio'], 1.0, atol=1e-6)


def test_model_mismatch_sees_a_gain_error():
    """1.5 x the model's gain: every gain ratio 1.5, residual 0.5, also across a lost profile."""
    rng = np.random.default_rng(5)
    m, n, pole, delay = 40, 8, 0.6, 2
    u, _ = np.linalg.qr(rng.normal(size=(m, n)))
    v, _ = np.linalg.qr(rng.normal(size=(n, n)))
    sigma = np.linspace(2.0, 0.5, n)
    plant = 1.5 * u @ np.diag(sigma) @ v.T
    mismatch = monitor.ModelMismatch(u, v, sigma, np.ones(n, bool), SampledFopdt(pole, delay),
                                     window=30)
    state, line, positions = np.zeros(n), [np.zeros(n)] * delay, np.zeros(n)
    disturbance = rng.normal(size=m)
    mismatch.update(positions, plant @ state + disturbance)
    for k in range(50):
        positions = positions + rng.normal(0, 0.1, n)
        line.append(positions)
        state = pole * state + (1 - pole) * line.pop(0)
        mismatch.update(positions, None if k == 35 else plant @ state + disturbance)
    figures = mismatch.figures()
    assert figures['samples'] == 30  # 48 comparisons (none into or out of the gap), window 30
    np.testing.assert_allclose(figures['gain_ratio'], 1.5, rtol=1e-9)
    assert figures['mismatch'] == pytest.approx(0.5, rel=1e-9)


def test_performance_monitor_skips_a_profile_with_nan_lanes():
    """A NaN profile is counted and leaves the window as it was (the split needs every lane)."""
    from cd_control.monitor.performance import PerformanceMonitor
    monitor = PerformanceMonitor(window=5)
    first = dict(monitor.on_profile(np.linspace(0.0, 1.0, 20)))
    bad = np.linspace(0.0, 1.0, 20)
    bad[3] = np.nan
    assert monitor.on_profile(bad) == first and monitor.skipped_profiles == 1
    assert monitor.profiles == 1 and first['window_scans'] == 1
    assert first['scan_2sigma'] == pytest.approx(2 * np.std(np.linspace(0.0, 1.0, 20)), rel=1e-12)
