"""The robot's hardware, emulated: byte-level device emulators on pseudo-terminals and sockets
(servos, leg actuators, AHRS, NatNet and Qualisys motion capture), the host that serves them
(`dyret emulate`), and the MuJoCo-driven physical state for hardware-in-the-loop rehearsal
(`dyret robot --emulate --physics`). It imports common, robot_agent (the protocol codecs) and
sim_agent (the model); robot_agent never imports it: the agent is handed its device endpoints.
"""
