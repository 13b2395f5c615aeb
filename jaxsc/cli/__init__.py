"""jaxsc.cli."""
