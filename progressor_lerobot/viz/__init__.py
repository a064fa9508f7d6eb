"""Reward plots (Rerun recordings, matplotlib summaries)."""
