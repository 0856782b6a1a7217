"""Closed-loop simulation of the application scenario (issue 3; in progress)."""
