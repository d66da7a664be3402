"""The simulation agent: DyRET in MuJoCo on surfaces A-D, behind the robot's bus interface.

model (MJCF from common/geometry), surfaces (the surface table, user config), sensors (AHRS and
motion capture with seeded noise), runner (one evaluation, no bus), core (SimCore, the
EvaluatorCore for common.evaluator_edge); `dyret sim` is dyret/sim.py. See sim_agent/README.md.
"""
