"""The 12 Dynamixel servos: the protocol 2.0 codec (protocol), the control tables as data (control_table), the bus driver over dynamixel-sdk (bus), the [servos] table of robot.toml (config)."""
