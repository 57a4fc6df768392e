# The single-phase boost rectifier of chapter 8 (fig. 8.1, table 8.1) and its controller design.
# Read by rectifier_control.circuit.load_circuit (section `circuit`) and
# rectifier_control.closed_loop.load_controller_config (section `controller`). Every field is
# range-checked; an error names the field (e.g. circuit.load_ohm) and the accepted range.
format_version: 1

circuit:
  inductance_h: 0.010          # L, table 8.1
  r_inductor_ohm: 0.2          # winding resistance of the 10 mH choke (assumed)
  r_shunt_ohm: 1.0             # current shunt in series with the inductor (sec. 8.5.1); R_esr = 1.2 ohm
  capacitance_f: 0.006         # C, table 8.1
  load_ohm: 75.0               # R, table 8.1
  source_peak_v: 12.0          # "12 VAC" read as the peak: 12 V RMS (16.97 V peak) could not be boosted to 15 V
  source_frequency_hz: 50.0    # sec. 8.5.2
  v_dc_setpoint_v: 15.0        # sec. 8.5.2; must satisfy the boost condition (eq. 8.8-8.9): 11.67 < V < 33.54
  carrier_hz: 10000.0          # PWM carrier = sampling rate (sec. 8.5.1)
  dead_time_s: 2.0e-6          # all four IGBTs off after each transition (sec. 8.2.1)
  forward_drop_v: 0.8          # per conducting IGBT/diode; two conduct at any time
  knee_current_a: 0.01         # the drop falls to zero over this current near the zero crossing (sec. 8.5.2.1)
  substeps: 20                 # switched simulator: integration sub-steps per carrier period
  current_noise_a: 0.0         # simulators: current sensor noise, A RMS (0: an ideal sensor)
  noise_seed: 0                # simulators: the noise's seed (a run repeats)

controller:
  mode: pi                     # pi | repetitive | resonator
  handover_periods: 1.0        # an add-on switched off fades out over this many source periods
  sync_tolerance_hz: 1.0e-6    # add-ons only while the source period is N samples to this (sec. 8.5.1)
  dq_loops:                    # sec. 8.4.1 (LQR + two diagonal PI) and 8.4.4 (outer voltage PI)
    current_scale_a: 0.05      # LQR weights by Bryson's rule
    voltage_scale_v: 1.0
    duty_scale: 0.1
    pi_crossover_hz: 300.0     # each PI loop around the LQR-stabilized plant
    pi_zero_ratio: 5.0         # PI zero at crossover / ratio
    voltage_crossover_hz: 3.0  # outer loop, far below the current loop
    voltage_zero_ratio: 3.0
    ripple_filter: 1           # outer loop reads V_c through a half-period moving average (notches 100 Hz)
    current_limit_a: 3.0       # clamp of the I_d reference (anti-windup)
  repetitive:                  # sec. 8.4.2
    q_order: 2                 # N_q of eq. 8.15 (order 2, sec. 8.5.2.1)
    learning_gain: 1.0
    period_samples: 0          # N of eq. 8.16; 0 = one source period (200 samples)
  resonator:                   # sec. 8.4.3
    # L's peaks in the DQ frame, where eq. 8.5 puts the odd harmonics: 3rd/5th at 200 Hz, 7th/9th at
    # 400 Hz, ..., 27th/29th at 1400 Hz. Sec. 8.5.2.3's six (50-400 Hz) reach no odd harmonic above
    # the 9th: config/dissertation_peaks.yaml, and README "Boost rectifier" for the comparison.
    peaks_hz: [200.0, 400.0, 600.0, 800.0, 1000.0, 1200.0, 1400.0]
    bandwidth_hz: 10.0         # -3 dB width of each peak (eq. 8.21: phase 90 deg at peak - BW/2)
    fir_taps: 16               # length of the FIR inverse F (eq. 8.24)
    fit_points: 200            # eq. 8.25: points over 0..Nyquist besides the peaks
    peak_weight: 300.0         # eq. 8.25: the peaks' weight against the band points'. 300 keeps eq. 8.22
                               # below 0.8 for a 6-15 mH choke; 1000 gives 0.74 at 10 mH but loses it
                               # below 7.62 mH (docstring of resonator.fir_inverse)
    ridge: 0.001
    learning_gain: 1.0
