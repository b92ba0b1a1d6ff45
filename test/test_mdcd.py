"""
Scanner and MD/CD separation (issue 13, item 1) against constructed truths.

Reference values: a CD profile and an MD variation built here (piecewise linear in time between
the scan turnarounds, which the least-squares estimator models exactly), the true CD profile
of the simulation for the error figures, and the stated statistics of the MD variation.
"""

from cd_core.mdcd import ExponentialFilter, ZigzagLeastSquares
from cd_core.metrics import two_sigma
from cd_core.model import load_model
from cd_design.svd import plant_svd
from cd_plant_sim.scanner import ScannerConfig, ScanningGauge
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest

from reference_values import streak_best_two_sigma  # noqa: I100 - the test folder's own helper
from test_controller import make_controller

M = 650


def true_cd():
    """Return a zero-mean CD profile with a streak and a wave (output units)."""
    x = np.arange(M)
    c = 0.1 * np.sin(2 * np.pi * x / 200.0) + 0.2 * np.exp(-0.5 * ((x - 300) / 8.0) ** 2)
    return c - c.mean()


def test_zigzag_head_and_timing():
    """Forward then backward traverses, each lane once, times (i + 1/2) T / m into the scan."""
    gauge = ScanningGauge(M, ScannerConfig(md_drift_std=0.0, md_white_std=0.0))
    first = gauge.scan(true_cd(), 0.0)
    second = gauge.scan(true_cd(), 20.0)
    np.testing.assert_array_equal(first['lanes'], np.arange(M))
    np.testing.assert_array_equal(second['lanes'], np.arange(M)[::-1])
    np.testing.assert_allclose(second['times_s'], 20.0 + (np.arange(M) + 0.5) * 20.0 / M)
    np.testing.assert_allclose(second['values'], true_cd()[::-1], atol=1e-15)


def test_md_variation_has_the_stated_standard_deviations():
    """Drift and white parts have std s_d and s_w (4,000 scans, 3 % for the slow drift)."""
    drift = ScanningGauge(M, ScannerConfig(md_drift_std=0.05, md_white_std=0.0,
                                           md_drift_time_constant_s=30.0), seed=1)
    white = ScanningGauge(M, ScannerConfig(md_drift_std=0.0, md_white_std=0.01), seed=1)
    d = np.concatenate([drift.md_variation() for _ in range(4000)])
    w = np.concatenate([white.md_variation() for _ in range(200)])
    assert np.std(d) == pytest.approx(0.05, rel=0.03)
    assert np.std(w) == pytest.approx(0.01, rel=0.01)


def test_least_squares_removes_md_linear_in_time_exactly():
    """An MD ramp (0.01 per s): the zigzag estimate is the CD profile to 1e-12."""
    gauge = ScanningGauge(M, ScannerConfig(md_drift_std=0.0, md_white_std=0.0))
    estimator = ZigzagLeastSquares(M, window=4, alpha=1.0)
    classic = ExponentialFilter(M, alpha=1.0)
    for s in range(12):
        scan = gauge.scan(true_cd(), 20.0 * s)
        values = scan['values'] + 0.5 + 0.01 * scan['times_s']
        estimate = estimator.update(values, scan['lanes'], scan['times_s'])
        naive = classic.update(values, scan['lanes'], scan['times_s'])
    np.testing.assert_allclose(estimate, true_cd(), atol=1e-12)
    assert 2 * np.std(naive - true_cd()) > 0.01  # the classic one keeps the MD ramp as a tilt


def errors(config, scans=200, seed=3):
    """Return the mean 2-sigma estimation error of the classic and the zigzag estimators."""
    gauge = ScanningGauge(M, config, seed=seed)
    estimators = (ExponentialFilter(M, 0.5), ZigzagLeastSquares(M, 4, 0.5))
    out = np.zeros(2)
    for s in range(scans):
        scan = gauge.scan(true_cd(), 20.0 * s)
        for i, est in enumerate(estimators):
            value = est.update(scan['values'], scan['lanes'], scan['times_s'])
            if s >= 10:
                out[i] += 2 * np.std(value - true_cd()) / (scans - 10)
    return out


def test_zigzag_beats_the_exponential_filter_under_md_drift():
    """Drift 0.2, T_d 30 s: the zigzag estimate's error is at least 10 % below the classic's."""
    classic, zigzag = errors(ScannerConfig(md_drift_std=0.2, md_drift_time_constant_s=30.0))
    assert zigzag < 0.9 * classic
    # White MD alone cannot be separated by either: the two are equal within 2 %.
    classic, zigzag = errors(ScannerConfig(md_drift_std=0.0, md_white_std=0.01))
    assert zigzag == pytest.approx(classic, rel=0.02)


@pytest.mark.parametrize('lanes, reason', [(np.arange(M - 1), 'each of'),
                                           (np.r_[0, np.arange(M - 1)], 'each of')])
def test_bad_scans_are_refused(lanes, reason):
    """A scan that misses or repeats lanes raises with the reason; the estimate is unchanged."""
    estimator = ZigzagLeastSquares(M)
    with pytest.raises(ValueError, match=reason):
        estimator.update(np.zeros(lanes.size), lanes, np.zeros(lanes.size))
    assert estimator.estimate is None


def closed_loop_two_sigma(**config):
    """Return the true profile's 2-sigma over the last 20 min of 80 min of SVD control."""
    model = load_model('paper_machine')
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=20.0, **config))
    controller = make_controller(model, plant_svd(model.interaction_matrix()))
    controller.start(sim.actuator_positions)
    sigmas = []
    for _ in range(240):
        step = controller.update(sim.profile())
        assert np.all(np.isfinite(step.setpoints)) and not step.held
        sim.step(step.setpoints)
        sigmas.append(two_sigma(sim.true_profile))
    return float(np.mean(sigmas[-60:]))


def test_price_of_the_scanner_in_closed_loop():
    """The loop on the scanner's estimate reaches the full-profile 2-sigma (within 1 %)."""
    full = closed_loop_two_sigma()
    assert full == pytest.approx(streak_best_two_sigma(), rel=1e-3)  # reaches the best
    for estimator in ('exponential', 'zigzag'):
        scanned = closed_loop_two_sigma(measurement='scanner', estimator=estimator)
        assert scanned <= 1.01 * full  # measured: 0.983 x full for both estimators
