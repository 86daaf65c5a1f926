"""Policies, replay, DDPG, action-robust RL, baselines, the curriculum trainer and checkpoints."""
