"""Shapes: procedural mugs, mesh intake, occupancy of a watertight mesh."""

from jaxsc.shapes.meshes import MeshError, load_mesh, load_mesh_dir
from jaxsc.shapes.mugs import MugParams, build_mug, make_mug, sample_mug_params
from jaxsc.shapes.occupancy import OccupancyOracle
from jaxsc.shapes.shape import Shape, axis_rotation

__all__ = [
    "MeshError", "MugParams", "OccupancyOracle", "Shape", "axis_rotation",
    "build_mug", "load_mesh", "load_mesh_dir", "make_mug",
    "sample_mug_params",
]
