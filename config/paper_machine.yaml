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
