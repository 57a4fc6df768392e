# Ch. 5: adaptive feedforward of the unbalance. Each AFC run has the LQGi alone beside it, with the
# same seed, and `experiment afc` compares their synchronous components (lock-in over whole
# revolutions of the encoder angle): a run-up from standstill to 500 Hz at 50 Hz/s (fig. 5.9, 5.11;
# MIMO on u, 90 1/s, adapting from 40 Hz), 500 Hz steady (sec. 5.5.2; 300 1/s on a 450-550 Hz band),
# 250 Hz with one and with two frequencies (sec. 5.5.3) and with e = y (geometric centering), and
# the AFC switched on at 200 Hz for its convergence time (sec. 5.2.1). `experiment afc` fills in
# each AFC run's design file (`design afc` for the add-on pair's LQGi, made on first use). The
# steady runs are measured over their last 0.5 s.
scenario: afc
version: 1
description: Ch. 5, MIMO adaptive feedforward of the unbalance against the LQGi alone
controller: addon_pair
metrics: [rms_um, effort_a, touchdown]
defaults:
  settle_s: 0.2
  duration_s: 1.0
runs:
  - name: lqgi/run_up
    spin_hz: 0.0
    duration_s: 10.3
    timeline:
      - {at_s: 0.2, node: amb_driver, set: {spin_ramp_hz_per_s: 50.0, spin_setpoint_hz: 500.0}}
  - name: afc/run_up
    spin_hz: 0.0
    duration_s: 10.3
    addon: {mode: afc, afc.gain: 90.0, afc.band_low_hz: 40.0, afc.band_high_hz: 520.0}
    timeline:
      - {at_s: 0.2, node: amb_driver, set: {spin_ramp_hz_per_s: 50.0, spin_setpoint_hz: 500.0}}
  - {name: lqgi/steady_500, spin_hz: 500.0}
  - name: afc/steady_500
    spin_hz: 500.0
    addon: {mode: afc, afc.gain: 300.0, afc.band_low_hz: 450.0, afc.band_high_hz: 550.0}
  - {name: lqgi/250, spin_hz: 250.0}
  - name: afc/one_freq_250
    spin_hz: 250.0
    addon: {mode: afc, afc.gain: 100.0, afc.band_low_hz: 200.0, afc.band_high_hz: 300.0}
  - name: afc/two_freq_250
    spin_hz: 250.0
    addon: {mode: afc, afc.harmonics: "1,2", afc.gain: 100.0, afc.band_low_hz: 200.0, afc.band_high_hz: 300.0}
  - name: afc/centering_250
    spin_hz: 250.0
    addon: {mode: afc, afc.objective: "y", afc.gain: 100.0, afc.band_low_hz: 200.0, afc.band_high_hz: 300.0}
  - name: afc/convergence_200
    spin_hz: 200.0
    settle_s: 0.3
    duration_s: 0.6
    addon: {mode: "off", afc.gain: 50.0}
    timeline:
      - {at_s: 0.3, node: amb_addon, set: {mode: afc}}
