# A scanning gauge instead of the full profile (issue 13): one zigzag scan per 20 s sample, MD
# drift (std 0.05 lbs, two lags of 120 s) and white MD (0.01 lbs per point) on every point; the
# controller runs on the zigzag least-squares MD/CD estimate. The price against fig8_epsilon:
# 2-sigma of the true profile (test_line_scenarios).
description: scanner with MD variation, zigzag least-squares MD/CD separation, streak
minutes: 60.0
parameters:
  design:
    lambda: auto
    epsilon: 0.12
  plant_sim:
    disturbance: streak
    measurement: scanner
    md_drift_std: 0.05
    md_white_std: 0.01
    md_cd_estimator: zigzag
