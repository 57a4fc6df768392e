# Sec. 3.4.4: circles and ovals at 200 Hz, translational (front and rear track) against rotational
# (front tracks, rear regulated), with the peak-filter add-on; tracking error and control effort.
scenario: orbits
version: 1
description: Sec. 3.4.4, translational against rotational orbits with the peak filter
controller: addon_pair
metrics: [rms_um, max_rms_um, effort_a, effort_total_a]
defaults:
  settle_s: 1.0
  duration_s: 0.5
  spin_hz: 0.0
  addon: {mode: peak}
runs:
  - {name: circle_translational, orbit: {shape: circle, frequency_hz: 200.0, amplitude_um: 7.5, motion: translational}}
  - {name: circle_rotational, orbit: {shape: circle, frequency_hz: 200.0, amplitude_um: 7.5, motion: rotational}}
  - {name: oval_translational, orbit: {shape: oval, frequency_hz: 200.0, amplitude_um: 7.5, motion: translational, oval_ratio: 0.5}}
  - {name: oval_rotational, orbit: {shape: oval, frequency_hz: 200.0, amplitude_um: 7.5, motion: rotational, oval_ratio: 0.5}}
