"""Shapes: procedural mugs and vessels, mesh intake, occupancy of a mesh."""

from jaxsc.shapes.meshes import MeshError, load_mesh, load_mesh_dir
from jaxsc.shapes.mugs import MugParams, build_mug, make_mug, sample_mug_params
from jaxsc.shapes.occupancy import OccupancyOracle
from jaxsc.shapes.shape import Shape, axis_rotation
from jaxsc.shapes.vessels import (
    VesselParams,
    build_vessel,
    make_vessel,
    sample_vessel_params,
    shape_tags,
)

__all__ = [
    "MeshError", "MugParams", "OccupancyOracle", "Shape", "VesselParams",
    "axis_rotation", "build_mug", "build_vessel", "load_mesh",
    "load_mesh_dir", "make_mug", "make_vessel", "sample_mug_params",
    "sample_vessel_params", "shape_tags",
]
