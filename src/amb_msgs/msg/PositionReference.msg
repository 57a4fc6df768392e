# The rotor position reference r for one sample, from an experiment runner or a cutting profile.

std_msgs/Header header     # stamp: time of the sample it applies to, s
uint64 sample              # index k of the sample this reference applies to
float64[4] positions       # reference rotor positions at the feedback sensors, m (V13, W13, V24, W24)
