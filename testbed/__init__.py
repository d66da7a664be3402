"""The robot's hardware, emulated: byte-level device emulators on pseudo-terminals and sockets
(servo_emulator, actuator_emulator, ahrs_emulator, natnet_emulator and qtm_emulator for the two
motion-capture protocols, each speaking the codec of its device folder in robot_agent.devices),
the one emulator host that serves them (host: `dyret emulate`, with the "body" pseudo-device of
`body` and the MuJoCo-driven physical state of `hil` as options) and the subprocess that runs it
for the tests and `dyret robot --emulate [--physics]` (launcher.EmulatorProcess). It imports
common, robot_agent (the protocol codecs) and sim_agent (the model); robot_agent never imports it:
the agent is handed the device tables that reach the emulators (EmulatorProcess.tables).
"""
