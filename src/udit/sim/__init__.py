"""Simulation: robosuite environments, the task table, scripted experts, the episode loop,
evaluation and collection. Nothing here knows of training."""
