"""The robot's devices, one folder each (servos, actuators, ahrs, mocap: codec, driver, configuration); `assembly` opens all four from the configuration, as the control loop uses them."""
