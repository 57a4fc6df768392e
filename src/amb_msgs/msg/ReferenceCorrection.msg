# The add-on controller's correction c added to the stabilizer's reference. It is computed
# from data up to sample k and applies to sample k+1 (DESIGN.md, "One sample, k").

std_msgs/Header header     # stamp: time of the sample it applies to, s
uint64 sample              # index of the sample this correction applies to (k+1)
float64[4] correction      # reference correction, m (V13, W13, V24, W24)
string controller          # name of the add-on mode that produced it, e.g. "repetitive", "peak", "off"
