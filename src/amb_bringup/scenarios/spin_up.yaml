# A run-up under the commissioning LQGi: levitating at 50 Hz, the spin setpoint goes to 300 Hz at
# 0.3 s with a 250 Hz/s ramp; the unbalance line sweeps through the error spectrum (the report's
# spectrogram, like figs. 5.9, 6.8 and 7.10), and a 5 um step on V13 at 1.2 s.
scenario: spin_up
version: 1
description: Run-up from 50 to 300 Hz with the commissioning LQGi, a reference step at 1.2 s
controller: commissioning
metrics: [rms_um, max_rms_um, peak_um, effort_a]
runs:
  - name: spin_up
    spin_hz: 50.0
    settle_s: 0.2
    duration_s: 1.3
    timeline:
      - {at_s: 0.3, node: amb_driver, set: {spin_ramp_hz_per_s: 250.0, spin_setpoint_hz: 300.0}}
    references:
      - {at_s: 1.2, positions_um: [5.0, 0.0, 0.0, 0.0]}
