# One sample of the spindle's sensors, published by amb_driver for sample k.
# Axis order everywhere: V13, W13, V24, W24 (front V, front W, rear V, rear W); tip axes V, W.

std_msgs/Header header     # stamp: time of the sample (simulated time in lockstep), s
uint64 sample              # sample index k, counted from 0 at driver start, dimensionless
float64[4] positions       # radial rotor displacement at the feedback sensors, m (V13, W13, V24, W24)
float64[2] tip             # tool-tip displacement, m (V, W)
float64 encoder_angle      # rotor angle from the encoder, rad, in [0, 2*pi)
float64 spin_hz            # spin rate, Hz (revolutions per second)
float64[2] housing_accel   # housing acceleration from the accelerometer, m/s^2 (V, W)
float64[2] tip_force       # force at the tool tip (hammer load cell, cutting dynamometer), N (V, W), over [t_k, t_k+1]
float64 injection_hz       # frequency of the sine or chirp injected on the sensor outputs at sample k, Hz; NaN without one
                           # (the signal generator's reference: what ch. 6's encoder-updated internal model uses for a line it injects)
bool touchdown             # true while the rotor touches a backup bearing
