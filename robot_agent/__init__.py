"""The robot agent on the tethered PC: its devices grouped by device under `devices/` (servos,
actuators, ahrs, mocap: each device's codec, driver and configuration), the safety supervisor, the
50 Hz control loop, the core (the robot's state machine behind common.evaluator_edge) and `agent`,
which assembles them on a zenoh session. Installs and runs with the `robot` extra only.
"""
