"""The leg-length actuator board: the rosserial codec (protocol) and its driver (board)."""
