# Table 8.1's rectifier and its controller design (config/rectifier.yaml's values: every field left
# out takes its default) with a noisy current sensor: white Gaussian noise of 5 mA RMS on the
# measured i_L, about what a 1 ohm shunt and its amplifier give on a bench. The repetitive add-on
# passes it at every harmonic, the resonator only at the odd harmonics its peaks reach (issue #9):
#     rectifier_experiment --config src/rectifier_control/config/noisy_current_sensor.yaml --out DIR
format_version: 1
circuit:
  current_noise_a: 0.005
  noise_seed: 0
