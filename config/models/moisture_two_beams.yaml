# A synthetic two-beam moisture machine with the structure of issue 15 (not an identified one):
# reel moisture in %, 466 bins of 15 mm, the sheet on bins 10..459 (1-based), sample time 30 s;
# a devronizer of 91 zones and hood dampers of 14 zones, both in % with absolute limits 0..100,
# both mapped linearly onto the sheet; the same damped-cosine response for both pairs, reflection
# padding at the sheet edges, negligible dynamics. cd_core.model.load_model reads it (every key is
# checked: an unknown one is refused); `predict moisture_two_beams --profile P`, `design`.
# Per beam also: max_bend1, max_bending (first/second differences), average_min, average_max.
name: moisture_two_beams
measurements:
  - name: moisture
    n_bins: 466
    units: '%'
    sheet: [9, 458]    # first and last on-sheet bin, 0-based
    bin_width_mm: 15.0
    target: 0.0        # deviation from the moisture setpoint (scalar or one value per bin)
    weight: 1.0        # per unit of the property; trades one measurement against another
beams:
  - name: devronizer
    n_zones: 91
    units: '%'
    minimum: 0.0       # scalar or a list of 91 per-zone values
    maximum: 100.0
    max_move: 20.0     # per sample, per zone
  - name: hood_dampers
    n_zones: 14
    units: '%'
    minimum: 0.0
    maximum: 100.0
    max_move: 20.0
responses:
  - measurement: moisture
    beam: devronizer
    response: {shape: damped_cosine, gain: -0.01335, width_lanes: 13.8, attenuation: 7.0,
               divergence: 0.15}
    mapping: {rule: uniform}   # zones spread evenly over the sheet's bins
    edge_padding: reflect
    dynamics: {theta_s: 0.0, tau_s: 1.0}
  - measurement: moisture
    beam: hood_dampers
    response: {shape: damped_cosine, gain: -0.01335, width_lanes: 13.8, attenuation: 7.0,
               divergence: 0.15}
    mapping: {rule: uniform}
    edge_padding: reflect
    dynamics: {theta_s: 0.0, tau_s: 1.0}
