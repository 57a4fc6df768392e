# Table 8.1's rectifier and its controller design (config/rectifier.yaml's values: every field left
# out takes its default) with the resonator's peaks where sec. 8.5.2.3 put them: 50, 150, 200, 250,
# 300 and 400 Hz in the DQ frame. In the delayed-beta frame of eq. 8.5 only two of them, 200 and
# 400 Hz, hold odd harmonics (the 3rd/5th and the 7th/9th); the other four land where the even
# harmonics are (-75 to -79 dB under PI, against -32 to -44 dB for the 3rd to the 9th), and no peak
# reaches an odd harmonic above the 9th. On the simulated bridge the resonator then reaches
# -41.4 dB over 40 harmonics, against the repetitive's -58.8 dB; summed to the 9th it leads,
# -71.6 against -66.6 dB (issue #9; config/rectifier.yaml's seven peaks lead over all 40):
#     rectifier_experiment --config src/rectifier_control/config/dissertation_peaks.yaml --out DIR
# Its 50 Hz peak is the one that cannot stand a source off synchronism: unchecked, the current
# passes twice its 0.53 A peak 2.7 s after +0.05 Hz, 5.8 s after +0.02 Hz, 22.9 s after -0.05 Hz:
#     rectifier_sync --config src/rectifier_control/config/dissertation_peaks.yaml --modes resonator \
#         --offsets-hz 0.05,0.02,-0.05 --seconds 30
format_version: 1
controller:
  resonator:
    peaks_hz: [50.0, 150.0, 200.0, 250.0, 300.0, 400.0]
