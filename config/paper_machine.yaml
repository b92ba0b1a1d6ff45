# Parameters of the paper machine of VanAntwerp, Featherstone and Braatz (2001), one section
# per node, in the standard ROS 2 format:
#   plant_sim --ros-args --params-file config/paper_machine.yaml
# Times are in seconds (REP 103). Write doubles with a decimal point (20.0, not 20): ROS 2
# refuses an integer for a double parameter. Sections are '/**/NODE:' so that they match the
# node in any namespace (-r __ns:=/pm1); write '/pm1/plant_sim:' to address one machine.

/**/plant_sim:
  ros__parameters:
    # --- fixed at start-up (read-only) ---
    model: paper_machine          # name of a shipped model (config/models/) or a YAML path
    sample_time: 20.0             # s; the 120 s dead time must be a whole number of samples

    # --- timing (live) ---
    mode: lockstep                # lockstep: wait for each setpoint; realtime: run on a timer
    time_scale: 1.0               # simulated s per wall s (realtime mode), > 0
    lockstep_timeout: 5.0         # wall s without setpoints before holding and advancing; 0 = forever

    # --- simulation (live; a change restarts the run at k = 0, as ~/reset) ---
    disturbance: streak           # none | streak | step_profile | random_walk | sinusoid
    disturbance_amplitude: 1.0    # output units (lbs)
    disturbance_width_lanes: 7.5  # lanes: streak standard deviation, random_walk smoothing
    disturbance_centre_lane: -1   # 0-based lane of the streak; -1 = middle (lane 325)
    disturbance_file: ''          # m-lane profile for step_profile (.npy, .yaml, .csv, text)
    disturbance_wavelength_lanes: 50.0  # lanes (sinusoid)
    disturbance_period_s: 0.0     # s (sinusoid in time; 0 = constant)
    disturbance_step_std: 0.01    # output units per sample (random_walk)
    noise_std: 0.0                # output units, white measurement noise per lane
    seed: 0                       # every random draw (noise, random walk, perturbations)
    uncertainty: none             # none | pade_delay | neg_pade_delay | full_block_random

    # Actuator limits (mils); .inf = no limit.
    actuator_min: -.inf
    actuator_max: .inf
    actuator_max_move: .inf       # per sample, > 0
    actuator_max_bending: .inf    # |u[j-1] - 2 u[j] + u[j+1]|, > 0
    measurement: full_profile     # full_profile | scanner (zigzag scan + MD/CD estimate)
    md_cd_estimator: exponential  # exponential | zigzag (scanner only)
    # stuck_zones: [60]           # zones that stick from faults_from_step on (simulation)

/**/design:
  ros__parameters:
    # --- fixed at start-up (read-only) ---
    model: paper_machine          # the same model as plant_sim's (the controller checks)
    sample_time: 20.0             # s, the controller's sample time
    n_frequencies: 400            # points of the mu grids (they follow theta, tau and pi / T)

    # --- the design (a change recomputes and republishes) ---
    method: imc_pi                # imc_pi (eq. 31) | imc_pid (eq. 29-30) | dk_full_order | full_block
    lambda: auto                  # auto = mu-optimal for the sampled loop (paper: 8.26 min), or s
    epsilon: 0.12                 # modes with sigma <= epsilon are left uncontrolled
    tau_p: 0.0                    # s, tau_p of w_P; 0 = method default: 300 (5 min), full_block 480
    dk_design_model: pade         # dk_full_order: pade (the seed) | sampled (exact sampled loop)
    dk_reduced: false             # dk_full_order: run the balanced-truncation controller
    w_io_gain: 0.1                # w_I = w_O steady-state gain: 10 % model error, eq. (46)
    w_io_high_gain: 1.0           # w_I = w_O at high frequency: 100 %
    w_io_time_constant_s: 60.0    # s (1 min)
    w_p_gain: 0.5                 # b of w_P, eq. (5): disturbance amplification below 2
    w_p_steady_state_error: 0.004 # 1 / w_P(0)

/**/svd_controller:
  ros__parameters:
    model: paper_machine          # designs for another model are refused
    sample_time: 20.0             # s (read-only), must equal the design's
    use_design_tuning: true       # take lambda, epsilon and the form from each design
    lambda: 495.6                 # s (live); refused if its robust-stability mu >= 1
    epsilon: 0.12                 # live
    controller_form: pi           # pi | pid (live)
    actuator_min: -.inf           # mils; the plant enforces its own limits as well
    actuator_max: .inf
    max_move: .inf                # per sample
    max_bending: .inf             # |u[j-1] - 2 u[j] + u[j+1]|
    enabled: true                 # false holds the actuators
    design_file: ''               # design.npz (or its folder); '' = latched design topics
    allow_nonrobust: false
    stale_timeout: 60.0           # wall s without a profile before holding
    max_missing_fraction: 0.25    # hold when more lanes than this are NaN
    # actuators_off_control: [12, 57]  # zones held, decoupling redesigned without them (live)
    auto_off_control: false       # take zones that do not follow their setpoints off control
    max_bend1: .inf               # |u[j+1] - u[j]|
    cleanup_trim: 0               # lanes off the sheet at each edge
    cleanup_edge_padding: none    # none | average | linear | reflection
