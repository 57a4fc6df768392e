"""Closed-loop identification of the AMB spindle: excitation, recording, HOARX, reduction, FRD, tip dynamics."""
