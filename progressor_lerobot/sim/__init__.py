"""Simulated stand-ins (Meta-World) for the paper's four UR5 tasks."""
