# Sec. 3.4.3: the same conditions as peak.yaml, the peak filter against phase compensation
# (eq. 3.14-3.17, with the 60 and 180 Hz hum targeted). Names: <condition>/<add-on>.
scenario: phase_comp
version: 1
description: Sec. 3.4.3, peak filter against phase compensation
controller: addon_pair
metrics: [rms_um, max_rms_um, peak_um]
defaults:
  settle_s: 1.0
  duration_s: 0.5
runs:
  - {name: spin_track_200/peak, spin_hz: 200.0, addon: {mode: peak}, orbit: {frequency_hz: 200.0, amplitude_um: 7.5}}
  - {name: spin_track_200/phase_comp, spin_hz: 200.0, addon: {mode: phase_comp}, orbit: {frequency_hz: 200.0, amplitude_um: 7.5}}
  - {name: spin_track_400/peak, spin_hz: 400.0, addon: {mode: peak}, orbit: {frequency_hz: 400.0, amplitude_um: 7.5}}
  - {name: spin_track_400/phase_comp, spin_hz: 400.0, addon: {mode: phase_comp}, orbit: {frequency_hz: 400.0, amplitude_um: 7.5}}
