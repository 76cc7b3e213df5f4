"""Learners with the Stable-Baselines3 API (online PPO-Lagrangian and the offline learners)."""
