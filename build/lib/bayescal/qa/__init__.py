"""Quality assurance: comparison of two array builds and acceptance against a spec."""
