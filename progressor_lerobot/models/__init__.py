"""Reward models: Progressor, and the R3M and VIP baselines."""
