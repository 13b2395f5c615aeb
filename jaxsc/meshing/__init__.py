"""jaxsc.meshing."""
