"""jaxsc.models."""
