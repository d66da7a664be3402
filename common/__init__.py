"""Shared by all agents: parameter space, gait, kinematics, fitness, messages, keys, bus helpers."""
