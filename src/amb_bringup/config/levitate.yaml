# Parameters for levitate.launch.py. Every value here is validated by the node on start-up.
amb_driver:
  ros__parameters:
    mode: lockstep            # the driver owns time and publishes /clock
    seed: 0
    command_timeout_s: 2.0    # wall time without an answer before the safe state
    wait_for_subscribers: 1   # the stabilizer
    spin_setpoint_hz: 0.0
    spin_ramp_hz_per_s: 100.0
amb_stabilizer:
  ros__parameters:
    use_sim_time: true
    shadow_samples: 500
