# Sec. 4.4: fault detection. The residual threshold of the monitor is calibrated first, offline:
# 1.5 times the largest residual peak of clean runs of table 3's four conditions. Then each fault
# class is injected at 1 s (settle_s: the metrics count from the injection) while spinning at
# 200 Hz and tracking the 200 Hz circle with the repetitive add-on on, at a size the LQGi alone
# survives: the monitor must raise a FAULT and switch the add-on off. Finally the four conditions
# run clean for 10 s each, where any FAULT is a false alarm.
scenario: faults
version: 1
description: Sec. 4.4, each fault class injected while spinning and tracking; clean runs for false alarms
controller: addon_pair
monitor_calibration: {duration_s: 1.0, margin: 1.5, seed: 1, mode: repetitive}
metrics: [fault_detected, alarm_code, detection_latency_ms, addon_off_after_ms, alarms, alarms_before, warnings,
          peak_um, touchdown]
defaults:
  spin_hz: 200.0
  settle_s: 1.0
  duration_s: 0.3
  addon: {mode: repetitive}
  orbit: {shape: circle, frequency_hz: 200.0, amplitude_um: 7.5, motion: rotational}
  monitor: {}
runs:
  - {name: fault/sensor_gain, fault: {kind: sensor_gain, axis: V13, gain: 0.5}}
  - {name: fault/sensor_dropout, fault: {kind: sensor_dropout, axis: V13, duration_s: 0.005}}
  - {name: fault/actuator_gain, fault: {kind: actuator_gain, axis: V13, gain: 0.7}}
  - {name: fault/amplifier_saturation, fault: {kind: amplifier_saturation, axis: V13, limit_a: 0.3}}
  - {name: fault/plant_change, fault: {kind: plant_change, tip_stiffness_n_per_m: 1.0e+6}}
  - {name: clean/levitate, spin_hz: 0.0, orbit: null, settle_s: 0.0, duration_s: 10.0}
  - {name: clean/track, spin_hz: 0.0, settle_s: 0.0, duration_s: 10.0}
  - {name: clean/spin, orbit: null, settle_s: 0.0, duration_s: 10.0}
  - {name: clean/spin_track, settle_s: 0.0, duration_s: 10.0}
