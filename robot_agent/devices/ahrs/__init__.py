"""The Xsens AHRS: the Xbus codec (protocol) and its driver (driver)."""
