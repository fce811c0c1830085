"""The perception service (see its README.md)."""
