"""Reward annotation of LeRobot datasets: one module per annotator."""
