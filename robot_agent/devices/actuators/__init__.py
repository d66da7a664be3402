"""The leg-length actuator board: the rosserial codec (protocol), its driver (board), the [actuators] table of robot.toml (config)."""
