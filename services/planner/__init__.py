"""The planner service (see its README.md)."""
