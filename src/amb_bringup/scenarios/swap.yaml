# Sec. 4.4: swapping controllers while the rotor spins. At 200 Hz spin, tracking the 200 Hz circle,
# the add-on goes off -> repetitive -> peak -> phase_comp -> off and the stabilizer A -> B -> A
# through the nodes' parameter services, one switch a second (B is a second LQGi designed from the
# same model). Halfway through the peak add-on's second, swapping the stabilizer while an add-on
# runs is unsafe (the add-on was designed for A) and must be refused. The metrics count from
# 0.5 s on: the peak |r - y| in the 100 ms after each applied switch, and in the last 100 ms of
# each configuration before the next. The fault monitor runs beside the loop with the threshold
# calibrated as in the faults scenario (for A with the repetitive add-on); it follows both
# stabilizer swaps, and any FAULT it raises is a false alarm.
scenario: swap
version: 1
description: Sec. 4.4, add-on and stabilizer swaps at 200 Hz spin tracking a 200 Hz circle
controller: addon_pair
monitor_calibration: {duration_s: 1.0, margin: 1.5, seed: 1, mode: repetitive}
metrics: [switches_applied, switches_rejected, switch_transients_um, worst_transient_um, steady_peak_um,
          steady_worst_um, lost_samples, touchdown, alarms, warnings]
runs:
  - name: swap
    spin_hz: 200.0
    settle_s: 0.5
    duration_s: 6.5
    addon: {mode: "off"}
    monitor: {}
    orbit: {shape: circle, frequency_hz: 200.0, amplitude_um: 7.5, motion: rotational}
    timeline:
      - {at_s: 1.0, node: amb_addon, set: {mode: repetitive, change_reason: scenario swap}}
      - {at_s: 2.0, node: amb_addon, set: {mode: peak, change_reason: scenario swap}}
      - at_s: 2.5
        node: amb_stabilizer
        set: {controller_file: "{second_controller}", change_reason: "scenario swap: unsafe on purpose"}
        expect: refused
      - {at_s: 3.0, node: amb_addon, set: {mode: phase_comp, change_reason: scenario swap}}
      - {at_s: 4.0, node: amb_addon, set: {mode: "off", change_reason: scenario swap}}
      - {at_s: 5.0, node: amb_stabilizer, set: {controller_file: "{second_controller}", change_reason: scenario swap}}
      - {at_s: 6.0, node: amb_stabilizer, set: {controller_file: "{controller}", change_reason: scenario swap}}
