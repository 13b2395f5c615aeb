"""jaxsc.shapes."""
