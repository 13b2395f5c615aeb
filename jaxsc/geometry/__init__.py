"""jaxsc.geometry."""
