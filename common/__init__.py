"""Shared by all agents: the hardware description (hardware), parameter space, gait, kinematics, fitness, the walk procedure (walk),
the command table (commands), messages, keys, bus helpers and the evaluator edge."""
