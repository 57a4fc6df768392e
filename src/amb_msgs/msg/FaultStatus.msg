# The health verdict of a watchdog or the residual-based fault detector (sec. 4.4).

uint8 OK = 0
uint8 WARN = 1
uint8 FAULT = 2

std_msgs/Header header     # stamp: time of the sample it judges, s
uint64 sample              # index k of the sample it judges
uint8 level                # OK, WARN or FAULT
string code                # machine-readable cause, e.g. "command_timeout", "touchdown", "residual"
string source              # name of the node that raised it
float64 residual           # value of the monitored quantity, in the unit of the check (m for residuals, s for timeouts)
float64 threshold          # threshold the residual is compared against, same unit as residual
string detail              # human-readable explanation
float64 frequency_hz       # Hz, the frequency of what the check found oscillating (chatter); 0 when none, NaN when not resolved
