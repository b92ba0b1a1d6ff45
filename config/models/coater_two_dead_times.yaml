# A synthetic coater with two beams whose dead times differ (not an identified machine):
# coat weight in g/m^2 and moisture in %, 120 bins of 25 mm each, the sheet on bins 5..114;
# a coating blade of 30 zones close to the scanner (dead time 30 s on both of its pairs) and a
# steam box of 20 zones further up the machine (60 s). Both lags are 40 s. The design and the
# controller compensate the difference with a 30 s delay of the blade's commands
# (cd_core.compensation): run it at a sample time that divides 30 s (15 s here).
name: coater_two_dead_times
measurements:
  - name: coat_weight
    n_bins: 120
    units: 'g/m^2'
    sheet: [4, 113]
    bin_width_mm: 25.0
    target: 0.0
    weight: 1.0
  - name: moisture
    n_bins: 120
    units: '%'
    sheet: [4, 113]
    bin_width_mm: 25.0
    target: 0.0
    weight: 2.0
beams:
  - name: blade
    n_zones: 30
    units: 'um'
    minimum: -50.0
    maximum: 50.0
    max_move: 10.0
  - name: steam_box
    n_zones: 20
    units: '%'
    minimum: 0.0
    maximum: 100.0
    max_move: 20.0
responses:
  - measurement: coat_weight
    beam: blade
    response: {shape: damped_cosine, gain: 0.08, width_lanes: 9.0, attenuation: 6.0,
               divergence: 0.1}
    mapping: {rule: uniform}
    edge_padding: reflect
    dynamics: {theta_s: 30.0, tau_s: 40.0}
  - measurement: moisture
    beam: blade
    response: {shape: damped_cosine, gain: 0.004, width_lanes: 9.0, attenuation: 6.0,
               divergence: 0.1}
    mapping: {rule: uniform}
    edge_padding: reflect
    dynamics: {theta_s: 30.0, tau_s: 40.0}
  - measurement: coat_weight
    beam: steam_box
    response: none
    dynamics: {theta_s: 60.0, tau_s: 40.0}
  - measurement: moisture
    beam: steam_box
    response: {shape: damped_cosine, gain: -0.02, width_lanes: 12.0, attenuation: 6.0,
               divergence: 0.1}
    mapping: {rule: uniform}
    edge_padding: reflect
    dynamics: {theta_s: 60.0, tau_s: 40.0}
