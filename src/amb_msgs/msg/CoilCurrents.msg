# The control-current command answering one sensor sample. Each axis' coil pair receives
# I_bias + i and I_bias - i, so a command of zero is bias current only.

std_msgs/Header header     # stamp: time of the sample it answers, s
uint64 sample              # index k of the BearingSensors sample this command answers
float64[4] currents        # control currents i, A (V13, W13, V24, W24)
string source              # full name of the node that sent it (/amb_stabilizer): a driver with a command_source takes only its commands
