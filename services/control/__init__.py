"""The control service (see its README.md)."""
