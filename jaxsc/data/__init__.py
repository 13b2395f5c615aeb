"""jaxsc.data."""
