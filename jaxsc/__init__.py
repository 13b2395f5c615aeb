"""jaxsc: single-view shape completion with uncertain regions, in JAX."""

__version__ = "0.1.0"
