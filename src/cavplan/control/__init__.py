"""Trajectory tracking: from the planned trajectory and the route to actuator commands."""
