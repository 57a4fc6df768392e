# Parameters for levitate.launch.py, applied after the graph's own (amb_bringup.graph): the graph
# sets the lockstep links (wait_for_subscribers, use_sim_time); what is here is for you to tune.
# Every value is validated by its node on start-up.
amb_driver:
  ros__parameters:
    command_timeout_s: 2.0    # wall time without an answer before the safe state
    spin_ramp_hz_per_s: 100.0
amb_stabilizer:
  ros__parameters:
    shadow_samples: 500
