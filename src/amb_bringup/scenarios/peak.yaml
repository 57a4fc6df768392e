# Sec. 3.4.2: spinning at 200 and 400 Hz and tracking a 7.5 um circle at the spin frequency; the
# classical repetitive add-on against the peak filter (eq. 3.9-3.12). Names: <condition>/<add-on>.
scenario: peak
version: 1
description: Sec. 3.4.2, classical repetitive against the peak filter
controller: addon_pair
metrics: [rms_um, max_rms_um, peak_um]
defaults:
  settle_s: 1.0
  duration_s: 0.5
runs:
  - {name: spin_track_200/repetitive, spin_hz: 200.0, addon: {mode: repetitive}, orbit: {frequency_hz: 200.0, amplitude_um: 7.5}}
  - {name: spin_track_200/peak, spin_hz: 200.0, addon: {mode: peak}, orbit: {frequency_hz: 200.0, amplitude_um: 7.5}}
  - {name: spin_track_400/repetitive, spin_hz: 400.0, addon: {mode: repetitive}, orbit: {frequency_hz: 400.0, amplitude_um: 7.5}}
  - {name: spin_track_400/peak, spin_hz: 400.0, addon: {mode: peak}, orbit: {frequency_hz: 400.0, amplitude_um: 7.5}}
