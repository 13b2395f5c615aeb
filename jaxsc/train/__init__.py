"""jaxsc.train."""
