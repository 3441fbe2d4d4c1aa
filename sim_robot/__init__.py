"""Simulated differential-drive robot with per-wheel slip, and the simulation clock."""
