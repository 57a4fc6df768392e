# The dissertation's spindle (ch. 2): an industrial high-speed machining spindle on two radial
# magnetic bearings (front 1400 N, rear 600 N), sampled at 10 kHz.
# Axial positions are metres from the tool tip (s = 0) towards the rear.
format_version: 1
name: dissertation_spindle

sampling:
  rate_hz: 10000.0

rotor:
  material: {youngs_modulus_pa: 2.1e11, density_kg_m3: 7850.0, poisson_ratio: 0.29}
  beam_theory: timoshenko
  max_element_length_m: 0.01
  modal_damping_ratio: 0.005
  mode_cutoff_hz: 5000.0
  # Stepped steel shaft: tool end, front journal, motor section, rear journal.
  segments:
    - {length_m: 0.07, outer_diameter_m: 0.030}
    - {length_m: 0.12, outer_diameter_m: 0.050}
    - {length_m: 0.16, outer_diameter_m: 0.0752}
    - {length_m: 0.15, outer_diameter_m: 0.0431}
  # Rigid disks, inertias of the hollow cylinders named in each comment (m = rho pi (ro^2 - ri^2) L,
  # Ip = m (ro^2 + ri^2) / 2, Id = m (3 (ro^2 + ri^2) + L^2) / 12). The motor rotor sits at mid-span,
  # where the second bending mode has its node and largest slope and the first hardly any: its polar
  # inertia is what splits mode 2 far more than mode 1 with speed (figs. 2.13-2.15).
  disks:
    # tool holder: steel, ro 28 mm on the 30 mm shaft, 40 mm long
    tool_holder: {position_m: 0.03, mass_kg: 0.5514, polar_inertia_kg_m2: 2.782e-4, diametral_inertia_kg_m2: 2.126e-4}
    # front bearing lamination stack: 7600 kg/m^3, 6.5 mm thick on the 50 mm journal, 40 mm long
    front_laminations: {position_m: 0.16, mass_kg: 0.3507, polar_inertia_kg_m2: 2.836e-4, diametral_inertia_kg_m2: 1.886e-4}
    # induction motor rotor: 7000 kg/m^3, 8 mm thick on the 75.2 mm section, 110 mm long
    motor: {position_m: 0.27, mass_kg: 1.6101, polar_inertia_kg_m2: 2.812e-3, diametral_inertia_kg_m2: 3.030e-3}
    # rear bearing lamination stack: 7600 kg/m^3, 6.5 mm thick on the 43.1 mm journal, 30 mm long
    rear_laminations: {position_m: 0.365, mass_kg: 0.2309, polar_inertia_kg_m2: 1.445e-4, diametral_inertia_kg_m2: 8.955e-5}

bearings:
  # force_constant = load capacity * gap^2 / I_max^2 (eq. 2.1 with one coil at I_max).
  front: {position_m: 0.16, nominal_gap_m: 0.00045, force_constant_n_m2_per_a2: 2.835e-6, bias_current_a: 2.0, max_coil_current_a: 10.0}
  rear: {position_m: 0.365, nominal_gap_m: 0.00045, force_constant_n_m2_per_a2: 1.215e-6, bias_current_a: 2.0, max_coil_current_a: 10.0}

amplifier:
  bandwidth_hz: 1500.0

sensors:
  front: {position_m: 0.105, bandwidth_hz: 7000.0, noise_rms_m: 2.0e-8, adc_bits: 16, range_m: 0.0005}
  rear: {position_m: 0.40, bandwidth_hz: 7000.0, noise_rms_m: 2.0e-8, adc_bits: 16, range_m: 0.0005}
  tip: {position_m: 0.0, bandwidth_hz: 20000.0, noise_rms_m: 3.0e-8, adc_bits: 16, range_m: 0.001}

backup_bearings:
  front: {position_m: 0.14, clearance_m: 0.000225}
  rear: {position_m: 0.385, clearance_m: 0.000225}
  contact_stiffness_n_m: 5.0e7
  contact_damping_n_s_m: 1.0e4

housing: {mass_kg: 45.0, natural_frequency_hz: 25.0, damping_ratio: 0.05}
accelerometer: {bandwidth_hz: 5000.0, noise_rms_m_s2: 0.005, adc_bits: 16, range_m_s2: 50.0}
encoder: {counts_per_rev: 8192}
spin: {max_speed_hz: 833.0, default_ramp_hz_per_s: 20.0}

disturbances:
  # Levels chosen so that the default LQGi (amb_control, ~50 Hz bandwidth) leaves about the RMS
  # errors of tables 3.1-3.2 (check: `demo`, or tests/amb_control/test_stabilizer_graph.py):
  # about 0.4-0.5 um per axis levitating (hum, broadband, noise), and several um of synchronous
  # vibration spinning at 200 Hz (runout and unbalance, the rear axes larger than the front).
  unbalance:
    # about G6.3 (e Omega = 6 mm/s at 500 Hz for the 12.3 kg rotor)
    enabled: true
    scale: 1.0
    masses:
      - {disk: tool_holder, kg_m: 4.0e-6, phase_deg: 0.0}
      - {disk: motor, kg_m: 2.0e-5, phase_deg: 60.0}
  runout:
    # mechanical and electrical runout of the sensor targets, 1x to 6x
    enabled: true
    scale: 1.0
    front: {amplitude_m: [2.2e-6, 8.0e-7, 4.0e-7, 2.5e-7, 1.5e-7, 1.0e-7], phase_deg: [240.0, 40.0, 110.0, 200.0, 250.0, 320.0]}
    rear: {amplitude_m: [2.9e-6, 7.0e-7, 3.5e-7, 2.0e-7, 1.5e-7, 1.0e-7], phase_deg: [180.0, 170.0, 20.0, 300.0, 90.0, 180.0]}
  hum:
    # mains pickup on the feedback probes; the 180 Hz phase is three times the 60 Hz phase
    enabled: true
    scale: 1.0
    amplitude_60hz_m: 3.0e-7
    amplitude_180hz_m: 1.2e-7
    phase_deg: [0.0, 90.0, 30.0, 120.0]
  broadband: {enabled: true, rms_m: 1.9e-7, cutoff_hz: 300.0}
  current_noise: {enabled: true, rms_a: 0.005}
  sine: {enabled: false, target: current, amplitude: 0.1, frequency_hz: 100.0, axes: [1.0, 0.0, 0.0, 0.0]}
  chirp: {enabled: false, target: current, amplitude: 0.1, start_hz: 10.0, stop_hz: 2500.0, duration_s: 1.0, axes: [1.0, 0.0, 0.0, 0.0]}
  impulse: {enabled: false, peak_force_n: 200.0, duration_s: 0.0003, direction_deg: 0.0, period_s: 0.0}
