# Ch. 7: the two encoder-free adaptive add-ons against the LQGi alone. Each experiment runs three
# times with the same seed: the LQGi alone, RHAC (sec. 7.3) and the decoupling controller (sec.
# 7.5), both with the 4x4 lattice of order 3 (sec. 7.3.3):
#   spin       levitate, spin up to 350 Hz at 175 Hz/s, hold 1 s, spin down (figs. 7.7-7.10, 7.19-7.20);
#   broadband  at standstill, white noise through a 4th-order Butterworth low-pass at 150 Hz added
#              at the sensor outputs (1 um RMS), the adaptation switched off at 2.5 s and the
#              filter left to predict as it was (figs. 7.11-7.12, 7.21);
#   both       the spin-up with the broadband disturbance (figs. 7.13-7.14).
# `experiment adaptive` fills in the design files (`design rhac` and `design decoupling` for the
# add-on pair's LQGi, made on first use) and reports the attenuation at the spin, per band and
# the largest error (amb_bringup.adaptive_experiment).
scenario: adaptive
version: 1
description: Ch. 7, receding-horizon and decoupling adaptive control against the LQGi alone
controller: addon_pair
metrics: [rms_um, touchdown]
defaults:
  settle_s: 0.5
  duration_s: 5.0
runs:
  - name: lqgi/spin
    timeline: &spin_up_and_down
      - {at_s: 0.5, node: amb_driver, set: {spin_ramp_hz_per_s: 175.0, spin_setpoint_hz: 350.0}}
      - {at_s: 3.5, node: amb_driver, set: {spin_setpoint_hz: 0.0}}
  - name: rhac/spin
    addon: {mode: rhac}
    timeline: *spin_up_and_down
  - name: decoupling/spin
    addon: {mode: decoupling}
    timeline: *spin_up_and_down

  - name: lqgi/broadband
    duration_s: 3.5
    driver: &broadband {disturbances.broadband.rms_m: 1.0e-6, disturbances.broadband.cutoff_hz: 150.0}
  - name: rhac/broadband
    duration_s: 3.5
    driver: *broadband
    addon: {mode: rhac}
    timeline:
      - {at_s: 2.5, node: amb_addon, set: {rhac.adapt: false}}
  - name: decoupling/broadband
    duration_s: 3.5
    driver: *broadband
    addon: {mode: decoupling}
    timeline:
      - {at_s: 2.5, node: amb_addon, set: {decoupling.adapt: false}}

  - name: lqgi/both
    driver: *broadband
    timeline: *spin_up_and_down
  - name: rhac/both
    driver: *broadband
    addon: {mode: rhac}
    timeline: *spin_up_and_down
  - name: decoupling/both
    driver: *broadband
    addon: {mode: decoupling}
    timeline: *spin_up_and_down

  # `experiment adaptive --compare`: the same spin-up with the other add-ons (ch. 3, 5, 6), for the
  # README's side-by-side: the AFC on e = u as ch. 5 runs it up (the synchronous current minimized,
# from the encoder; on e = y its LTI equivalent is unstable above 340 Hz for any gain), the adaptive
  # internal model estimating the spin (no encoder; one notch, its band to 400 Hz) and the
  # repetitive add-on of the add-on pair (its internal model at 100 Hz).
  - name: afc/spin
    addon: {mode: afc, afc.gain: 90.0, afc.band_low_hz: 40.0, afc.band_high_hz: 520.0}
    timeline: *spin_up_and_down
  - name: adaptive_im/spin
    addon: {mode: adaptive_im, adaptive_im.band_high_hz: 400.0, adaptive_im.forgetting: 0.998}
    timeline: *spin_up_and_down
  - name: repetitive/spin
    addon: {mode: repetitive}
    timeline: *spin_up_and_down
