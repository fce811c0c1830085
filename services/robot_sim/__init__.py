"""The robot_sim service (see its README.md)."""
