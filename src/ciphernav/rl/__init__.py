"""PPO training and evaluation of the teacher (Stable-Baselines3)."""
