"""Package data: the demo array (read with importlib.resources)."""
