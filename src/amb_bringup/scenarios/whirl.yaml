# Sec. 2.4, figs. 2.13-2.15: multisines around the first bending mode at several spin speeds, one
# graph each, under the commissioning LQGi; the mode splits into its backward and forward whirl.
scenario: whirl
version: 1
description: Sec. 2.4, forward and backward whirl of the 1.1 kHz bending mode at 0, 200 and 400 Hz
controller: commissioning
identification:
  kind: whirl
  speeds_hz: [0.0, 200.0, 400.0]
  mode_hz: 1100.0
  seed: 0
