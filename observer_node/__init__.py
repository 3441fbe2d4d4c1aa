"""Distributed observer of the leader state (issue 3)."""
