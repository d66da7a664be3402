"""The Xsens AHRS: the Xbus codec (protocol), its driver (driver), the [ahrs] table of robot.toml (config)."""
