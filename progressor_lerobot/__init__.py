"""progressor-lerobot: PROGRESSOR reward models, reward annotation of LeRobot datasets, RWR-ACT."""

__version__ = "0.1.0"
