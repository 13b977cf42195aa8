"""Reinforcement learning with stable-baselines3: loading policies safely, presets, training."""
