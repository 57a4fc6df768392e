# The identification excitation x added to the stabilizer's reference (sec. 2.3).

std_msgs/Header header     # stamp: time of the sample it applies to, s
uint64 sample              # index k of the sample this excitation applies to
float64[4] excitation      # reference excitation, m (V13, W13, V24, W24)
string signal              # signal kind, e.g. "prbs", "multisine", "noise", "none"
