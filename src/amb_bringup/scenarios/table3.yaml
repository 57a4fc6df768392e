# Sec. 3.4.1, tables 3.1 and 3.2: levitating; tracking a 200 Hz circle of 7.5 um on the front axes
# with the rear regulated; spinning at 200 Hz; spinning and tracking. Each with the LQGi alone and
# with the classical repetitive add-on (eq. 3.3-3.4). Run names are <controller>/<condition>.
scenario: table3
version: 1
description: Sec. 3.4.1, tables 3.1-3.2, LQGi alone and with the repetitive add-on
controller: addon_pair
metrics: [rms_um, max_rms_um, peak_um, effort_a]
defaults:
  settle_s: 1.0
  duration_s: 0.5
runs:
  - {name: lqgi/levitate, spin_hz: 0.0}
  - {name: repetitive/levitate, spin_hz: 0.0, addon: {mode: repetitive}}
  - name: lqgi/track
    spin_hz: 0.0
    orbit: {shape: circle, frequency_hz: 200.0, amplitude_um: 7.5, motion: rotational}
  - name: repetitive/track
    spin_hz: 0.0
    addon: {mode: repetitive}
    orbit: {shape: circle, frequency_hz: 200.0, amplitude_um: 7.5, motion: rotational}
  - {name: lqgi/spin, spin_hz: 200.0}
  - {name: repetitive/spin, spin_hz: 200.0, addon: {mode: repetitive}}
  - name: lqgi/spin_track
    spin_hz: 200.0
    orbit: {shape: circle, frequency_hz: 200.0, amplitude_um: 7.5, motion: rotational}
  - name: repetitive/spin_track
    spin_hz: 200.0
    addon: {mode: repetitive}
    orbit: {shape: circle, frequency_hz: 200.0, amplitude_um: 7.5, motion: rotational}
