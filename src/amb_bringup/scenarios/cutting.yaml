# Sec. 4.2-4.3: boring, and chatter. At 100 and 150 Hz spin the tool bores a circle (no orbit) at
# 0.8 and 1.25 times the turning cutter's stability lobe (amb_control.stability_lobes, from the
# rig's linearization at the spin with the loop's controller), and a 20/40 um oval (a 1x orbit of
# 20 um on V and 40 um on W, front and rear together, so the tip follows it) at 0.8 of the lobe,
# with the LQGi alone and with an add-on: the repetitive one at 100 Hz; at 150 Hz, where no whole number of
# samples makes a period at 10 kHz, a peak filter on 150-600 Hz (`experiment cutting` designs it from the
# add-on file's inversion filter when that file's peak filter misses the spin). The cut starts at settle_s and the metrics
# count from there. The fault monitor runs beside it (threshold calibrated as for the faults
# scenario); on chatter or any FAULT it takes the tool out of the cut, turns the add-on off and
# spins down. The last run injects a sensor fault 0.3 s into an oval's cut (a sensor gain shows
# in proportion to the signal, so on the oval, not on a centred circle): the tool must be out
# within 20 ms. `experiment cutting` sets each run's feed from the lobes (cutting.feed_mm_per_s, K_c at
# its default 5700 N/mm^2); run as it is, every run cuts at the default feed, far inside the lobes.
scenario: cutting
version: 1
description: Sec. 4.2-4.3, boring at both sides of the stability lobe, circles and ovals, and a fault mid-cut
controller: addon_pair
monitor_calibration: {duration_s: 1.0, margin: 1.5, seed: 1, mode: repetitive}
metrics: [rms_um, max_rms_um, peak_um, touchdown, chatter, chatter_hz, form_error_um, form_error_pv_um,
          retract_after_ms, alarms, alarms_before, alarm_code, fault_detected, detection_latency_ms,
          addon_off_after_ms]
defaults:
  settle_s: 0.5
  duration_s: 0.6
  monitor: {}
  timeline:
    - {at_s: 0.5, node: amb_driver, set: {cutting.enabled: true}}
runs:
  - {name: lqgi/100/circle_0.8, spin_hz: 100.0, labels: {factor: "0.8"}}
  - {name: lqgi/100/circle_1.25, spin_hz: 100.0, labels: {factor: "1.25"}}
  - name: lqgi/100/oval_0.8
    spin_hz: 100.0
    labels: {factor: "0.8"}
    orbit: {shape: oval, frequency_hz: 100.0, amplitude_um: 20.0, oval_ratio: 2.0, motion: translational}
  - {name: lqgi/150/circle_0.8, spin_hz: 150.0, labels: {factor: "0.8"}}
  - {name: lqgi/150/circle_1.25, spin_hz: 150.0, labels: {factor: "1.25"}}
  - name: lqgi/150/oval_0.8
    spin_hz: 150.0
    labels: {factor: "0.8"}
    orbit: {shape: oval, frequency_hz: 150.0, amplitude_um: 20.0, oval_ratio: 2.0, motion: translational}
  - {name: repetitive/100/circle_0.8, spin_hz: 100.0, labels: {factor: "0.8"}, addon: {mode: repetitive}}
  - {name: repetitive/100/circle_1.25, spin_hz: 100.0, labels: {factor: "1.25"}, addon: {mode: repetitive}}
  - name: repetitive/100/oval_0.8
    spin_hz: 100.0
    labels: {factor: "0.8"}
    addon: {mode: repetitive}
    orbit: {shape: oval, frequency_hz: 100.0, amplitude_um: 20.0, oval_ratio: 2.0, motion: translational}
  - {name: peak/150/circle_0.8, spin_hz: 150.0, labels: {factor: "0.8"}, addon: {mode: peak}}
  - {name: peak/150/circle_1.25, spin_hz: 150.0, labels: {factor: "1.25"}, addon: {mode: peak}}
  - name: peak/150/oval_0.8
    spin_hz: 150.0
    labels: {factor: "0.8"}
    addon: {mode: peak}
    orbit: {shape: oval, frequency_hz: 150.0, amplitude_um: 20.0, oval_ratio: 2.0, motion: translational}
  - name: fault/100/sensor_gain
    spin_hz: 100.0
    settle_s: 0.8
    duration_s: 0.2
    labels: {factor: "0.8"}
    addon: {mode: repetitive}
    orbit: {shape: oval, frequency_hz: 100.0, amplitude_um: 20.0, oval_ratio: 2.0, motion: translational}
    fault: {kind: sensor_gain, axis: V13, gain: 0.5}
