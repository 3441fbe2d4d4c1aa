"""Bringup and tools: the ``swarm`` CLI, topology files, process supervision, recording, reports."""
