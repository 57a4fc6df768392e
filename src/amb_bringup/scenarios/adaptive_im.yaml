# Ch. 6: geometric centering with the adaptive internal model, no encoder. Each experiment runs
# three times with the same seed: the LQGi alone, the notches at the encoder's spin (and at the
# injection's reference frequency), and the notches at the lattice's estimates (sec. 6.2):
#   table6_1  spin-up 0 -> 250 Hz and back at 250 Hz/s, one notch (table 6.1);
#   table6_2  the same with a 100 Hz line of 3 um injected on the V13 output, two notches (6.2);
#   table6_3  spin-up to 125 Hz, then 250 Hz (2x) injected on V13, two notches (6.3);
#   table6_4  250 Hz with a chirp 150 -> 350 Hz over 2 s on V13, crossing the spin (6.4).
# The injections act on the rig file's axes (V13 alone: per-axis weights are not parameters).
# Tuning (sec. 6.2.1): the estimators forget faster than the default (lambda 0.998, 50 ms of
# memory) to follow the 250 Hz/s ramps; one notch may be 30 Hz wide (eq. 6.4 holds, 0.92), two
# must stay at the default 10 Hz (at 15 Hz two coinciding notches break eq. 6.4).
# `experiment adaptive_im` fills in the design file (`design adaptive_im` for the add-on pair's
# LQGi, made on first use) and reports the RMS per axis over each run's measured span.
scenario: adaptive_im
version: 1
description: Ch. 6, the adaptive internal model against the encoder-updated one and the LQGi alone
controller: addon_pair
metrics: [rms_um, touchdown]
defaults:
  settle_s: 0.2
runs:
  - name: lqgi/table6_1
    duration_s: 2.4
    timeline: &spin_up_and_down
      - {at_s: 0.2, node: amb_driver, set: {spin_ramp_hz_per_s: 250.0, spin_setpoint_hz: 250.0}}
      - {at_s: 1.5, node: amb_driver, set: {spin_setpoint_hz: 0.0}}
  - name: encoder/table6_1
    duration_s: 2.4
    addon: {mode: adaptive_im, adaptive_im.frequency_source: encoder, adaptive_im.width_hz: 30.0}
    timeline: *spin_up_and_down
  - name: estimate/table6_1
    duration_s: 2.4
    addon: {mode: adaptive_im, adaptive_im.width_hz: 30.0, adaptive_im.forgetting: 0.998}
    timeline: *spin_up_and_down

  - name: lqgi/table6_2
    duration_s: 2.4
    driver: &line_100
      {disturbances.sine.enabled: true, disturbances.sine.target: output, disturbances.sine.amplitude: 3.0e-6,
       disturbances.sine.frequency_hz: 100.0}
    timeline: *spin_up_and_down
  - name: encoder/table6_2
    duration_s: 2.4
    driver: *line_100
    addon: {mode: adaptive_im, adaptive_im.frequency_source: encoder, adaptive_im.frequencies: 2,
            adaptive_im.encoder_harmonics: "1,0", adaptive_im.initial_hz: "150,80"}
    timeline: *spin_up_and_down
  - name: estimate/table6_2
    duration_s: 2.4
    driver: *line_100
    addon: {mode: adaptive_im, adaptive_im.frequencies: 2, adaptive_im.initial_hz: "150,80",
            adaptive_im.forgetting: 0.998}
    timeline: *spin_up_and_down

  - name: lqgi/table6_3
    duration_s: 1.5
    timeline: &spin_to_125
      - {at_s: 0.2, node: amb_driver, set: {spin_ramp_hz_per_s: 250.0, spin_setpoint_hz: 125.0}}
      - {at_s: 0.7, node: amb_driver, set: {disturbances.sine.enabled: true, disturbances.sine.target: output,
                                            disturbances.sine.amplitude: 3.0e-6, disturbances.sine.frequency_hz: 250.0}}
  - name: encoder/table6_3
    duration_s: 1.5
    addon: {mode: adaptive_im, adaptive_im.frequency_source: encoder, adaptive_im.frequencies: 2,
            adaptive_im.encoder_harmonics: "1,2", adaptive_im.initial_hz: "100,200"}
    timeline: *spin_to_125
  - name: estimate/table6_3
    duration_s: 1.5
    addon: {mode: adaptive_im, adaptive_im.frequencies: 2, adaptive_im.initial_hz: "100,200",
            adaptive_im.forgetting: 0.998}
    timeline: *spin_to_125

  - name: lqgi/table6_4
    spin_hz: 250.0
    duration_s: 2.2
    timeline: &chirp_across
      - {at_s: 0.3, node: amb_driver, set: {disturbances.chirp.enabled: true, disturbances.chirp.target: output,
                                            disturbances.chirp.amplitude: 3.0e-6, disturbances.chirp.start_hz: 150.0,
                                            disturbances.chirp.stop_hz: 350.0, disturbances.chirp.duration_s: 2.0}}
  - name: encoder/table6_4
    spin_hz: 250.0
    duration_s: 2.2
    addon: {mode: adaptive_im, adaptive_im.frequency_source: encoder, adaptive_im.frequencies: 2,
            adaptive_im.encoder_harmonics: "1,0", adaptive_im.initial_hz: "250,150", adaptive_im.band_high_hz: 400.0}
    timeline: *chirp_across
  - name: estimate/table6_4
    spin_hz: 250.0
    duration_s: 2.2
    addon: {mode: adaptive_im, adaptive_im.frequencies: 2, adaptive_im.initial_hz: "250,150",
            adaptive_im.band_high_hz: 400.0, adaptive_im.forgetting: 0.998}
    timeline: *chirp_across
