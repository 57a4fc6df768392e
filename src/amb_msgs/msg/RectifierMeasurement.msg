# One sample of the single-phase boost rectifier, synchronized with the PWM carrier (sec. 8.2.1).

std_msgs/Header header     # stamp: time of the sample, s
uint64 sample              # sample index k, counted from 0 at driver start
float64 source_voltage     # AC source voltage v_s, V
float64 input_current      # inductor (input) current i_L, A
float64 dc_voltage         # output capacitor voltage V_C, V
float64 source_angle       # phase angle of the source voltage, rad, in [0, 2*pi)
