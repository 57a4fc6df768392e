# Levitation with the commissioning LQGi (the rig's physical model reduced by balanced truncation):
# driver and stabilizer in lockstep; the RMS position error per axis after settling.
scenario: levitate
version: 1
description: Levitation with the commissioning LQGi, sec. 2.5
controller: commissioning
metrics: [rms_um, peak_um, effort_a, samples]
runs:
  - name: levitate
    spin_hz: 0.0
    settle_s: 0.2
    duration_s: 1.0
