"""The AMB spindle rig: rotor, bearing, sensor and disturbance models, the simulator, and the driver node."""
