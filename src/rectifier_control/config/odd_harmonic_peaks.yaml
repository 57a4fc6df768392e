# Table 8.1's rectifier and its controller design (config/rectifier.yaml's values: every field left
# out takes its default) with the resonator's peaks where the delayed-beta DQ frame (eq. 8.5) puts
# the input current's odd harmonics: the 3rd and 5th at 200 Hz, the 7th and 9th at 400 Hz, and so
# on to the 27th and 29th at 1400 Hz. Four of the dissertation's six peaks (sec. 8.5.2.3: 50, 150,
# 250, 300 Hz) land where this frame holds only the even harmonics, and the six reach no odd
# harmonic above the 9th. With these seven the resonator leads the repetitive over 40 harmonics,
# as in table 8.2, and eq. 8.22's small gain is 0.74 with the same 16-tap FIR (issue #9):
#     rectifier_experiment --config src/rectifier_control/config/odd_harmonic_peaks.yaml --out DIR
# Without the 50 Hz peak it also stands off synchronism: unchecked, it holds its 0.53 A peak for
# 30 s at +0.05, +0.02 and -0.05 Hz, where the six pass twice it after 2.6-22.7 s:
#     rectifier_sync --config src/rectifier_control/config/odd_harmonic_peaks.yaml --modes resonator \
#         --offsets-hz 0.05,0.02,-0.05 --seconds 30
format_version: 1
controller:
  resonator:
    peaks_hz: [200.0, 400.0, 600.0, 800.0, 1000.0, 1200.0, 1400.0]
