"""Shared by all agents: parameter space, gait, kinematics, fitness, the walk procedure (walk),
the command table (commands), messages, keys, bus helpers and the evaluator edge."""
