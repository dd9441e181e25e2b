"""RAIL: robust offline to adaptive online imitation learning under distribution shift."""

__version__ = "0.1.0"
