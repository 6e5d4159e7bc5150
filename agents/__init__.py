"""Reinforcement-learning agents: training scripts and policy loading (stable-baselines3)."""
