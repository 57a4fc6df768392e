# The bridge duty command answering one rectifier sample: the averaged switching function
# D = s1A - s2A of eq. 8.4, compared against the triangular carrier by bipolar sinusoidal PWM.

std_msgs/Header header     # stamp: time of the sample it answers, s
uint64 sample              # index k of the RectifierMeasurement sample this command answers
float64 duty               # duty D, dimensionless, in [-1, 1]
