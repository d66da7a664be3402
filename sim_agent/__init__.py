"""The simulation agent: DyRET in MuJoCo on surfaces A-D, behind the robot's bus interface.

model (MJCF from common/geometry), surfaces (the surface table, user config), sensors (AHRS and
motion capture with seeded noise), runner (the simulated body of common.walk's
walk procedure, one evaluation with no bus, and the manual walk), core (SimCore, the
EvaluatorCore for common.evaluator_edge); `dyret sim` is dyret/sim.py. See sim_agent/README.md.
"""
