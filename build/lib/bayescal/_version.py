"""The one version string of bayescal (pyproject reads it from here)."""

__version__ = "0.2.0"
