"""The intent service (see its README.md)."""
