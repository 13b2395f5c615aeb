"""jaxsc.uncertainty."""
