"""Follower formation controller (issue 3)."""
