"""Ground-truth uncertain regions on a regular grid, for their mesh's CD.

The dataset stores a view's uncertain labels at its query points only, and
those are uniform random, not on a grid. The official evaluation marks the
128^3 grid cells nearest to label-2 points, meshes them and smooths the
result (method brief §7); the nearest labelled point is up to half the
query spacing away (0.03 object sizes in the inner cube, 0.07 outside it,
where a swept handle often reaches), which is the size of the effect being
measured. Instead, the region is recomputed *exactly the way the labels
were made* at the nodes of a regular grid:

1. The view is synthesised again from the object's seeds
   (`generation.object_seeds`, `generation.random_view`); its cloud must
   equal the stored one bit for bit, or `DatasetError` is raised (a
   dataset from another generator, or a changed mesh file).
2. A `data.uncertain.RegionLabeller` over the grid nodes (canonical frame)
   labels them with the dataset's `UncertainConfig`: the same consistent
   poses, the same seen-free cut, the same shell around the certain body
   (measured to body grid nodes, which are denser than the queries).
3. Nodes outside the model's net cube are cleared, as the point metrics
   count only queries inside it; marching cubes at 0.5 meshes the nodes
   (`meshing.marching.extract_mesh`), then the mesh goes to the view's net
   frame as `views.GroundTruth.net_mesh` maps the object.

The grid covers every turn of the object (the box of its convex hull
turned by each pose angle); its node spacing is `1 / cells` object sizes
(canonical objects have unit largest extent), so the mesh lies within
half a cell of the labelled boundary. The costly part, the occupancy of
every node under every turn, is computed once per object and kept for its
views (`cache_size` objects).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Mapping

import numpy as np
import trimesh

from jaxsc.data import dataset as dataset_lib
from jaxsc.data import generation, objects, queries, uncertain
from jaxsc.meshing import marching
from jaxsc.meshing.grid import VoxelGrid
from jaxsc.render import raycast
from jaxsc.shapes import axis_rotation

# Cells of margin around the turned object, so the region never touches
# the grid's faces.
_MARGIN_CELLS = 2


def turned_box(shape, angles: np.ndarray, margin: float
               ) -> tuple[np.ndarray, float]:
  """A cube holding the shape under every turn about its axis.

  Args:
    shape: a `Shape` (canonical frame).
    angles: `(k,)` pose angles, radians.
    margin: added on every side.

  Returns:
    `(centre (3,), side)` of the cube.
  """
  hull = shape.mesh.convex_hull.vertices
  turned = []
  for angle in np.asarray(angles, np.float64):
    turn = axis_rotation(shape.axis_point, shape.axis_dir, angle)
    turned.append(hull @ turn[:3, :3].T + turn[:3, 3])
  turned = np.concatenate(turned)
  lo, hi = turned.min(0) - margin, turned.max(0) + margin
  return (lo + hi) / 2.0, float(np.max(hi - lo))


class UncertainTruth:
  """Ground-truth uncertain meshes of a dataset's views (module docstring).

  Args:
    root: the dataset directory.
    cells: grid nodes per object size.
    cache_size: objects whose grid occupancies are kept.
    region_cache_size: views whose regions are kept, so that several
      models scored on the same views (`jaxsc evaluate`'s columns) label
      each view once (a 64^3 region is 256 KiB).
  """

  def __init__(self, root: str, cells: int = 64, cache_size: int = 2,
               region_cache_size: int = 1024):
    if not isinstance(cells, int) or cells < 4:
      raise ValueError(f"cells must be an integer >= 4, got {cells!r}")
    self.root = root
    self.cells = cells
    self._dataset = dataset_lib.Dataset(root)
    self._config = self._dataset.config
    self._sources = dataset_lib.read_manifest(root)["sources"]
    self._cache: collections.OrderedDict = collections.OrderedDict()
    self._cache_size = cache_size
    self._regions: collections.OrderedDict = collections.OrderedDict()
    self._region_cache_size = region_cache_size

  def _object(self, obj: int):
    """`(shape, renderer, labeller, grid, centre)` of object `obj`."""
    if obj in self._cache:
      self._cache.move_to_end(obj)
      return self._cache[obj]
    shape = objects.make_shape(self._sources[obj])
    config = self._config.uncertain
    centre, side = turned_box(
      shape, config.angles,
      config.envelope_margin + _MARGIN_CELLS / self.cells)
    grid = VoxelGrid(max(2, math.ceil(side * self.cells)), side - 1.0)
    axis = grid.axis().astype(np.float64)
    index = np.stack(np.meshgrid(*(np.arange(grid.resolution),) * 3,
                                 indexing="ij"), -1).reshape(-1, 3)
    nodes = axis[index] + centre
    renderer = raycast.Renderer(shape.mesh)
    # Every other node per axis probes where the turns change occupancy,
    # as the uniform queries do in generation; the rest is tested there.
    labeller = uncertain.RegionLabeller(
      shape, nodes, (index % 2 == 0).all(-1), renderer=renderer,
      config=config)
    entry = (shape, renderer, labeller, grid, centre)
    self._cache[obj] = entry
    if len(self._cache) > self._cache_size:
      self._cache.popitem(last=False)
    return entry

  def canonical_region(self, view: int) -> tuple[np.ndarray, VoxelGrid,
                                                 np.ndarray]:
    """The uncertain region of a stored view at the grid nodes.

    Args:
      view: the view's global index (`object * views_per_object + j`).

    Returns:
      `(region (r, r, r) bool, grid, centre (3,))`: node `[i, j, k]` lies at
      `grid.axis()[[i, j, k]] + centre` in the canonical object frame.

    Raises:
      DatasetError: if the view cannot be synthesised again exactly.
    """
    view = int(view)
    if view in self._regions:
      self._regions.move_to_end(view)
      return self._regions[view]
    obj, j = divmod(view, self._config.views_per_object)
    shape, renderer, labeller, grid, centre = self._object(obj)
    seed = generation.object_seeds(self._config, obj)[1][j]
    again = generation.random_view(self._config, shape,
                                   np.random.default_rng(seed), renderer)
    stored = self._dataset.view(view)
    if not np.array_equal(again.points_cam.astype(np.float32),
                          stored.points):
      raise dataset_lib.DatasetError(
        f"{self.root}: view {view} of object {obj} does not synthesise "
        "again as stored (another generator version or mesh file); its "
        "ground-truth uncertain mesh cannot be rebuilt")
    region = labeller.region(again).uncertain
    found = region.reshape((grid.resolution,) * 3), grid, centre
    self._regions[view] = found
    while len(self._regions) > self._region_cache_size:
      self._regions.popitem(last=False)
    return found

  def net_mesh(self, element: Mapping, padding: float = 1.5
               ) -> trimesh.Trimesh:
    """The true uncertain region of an `evaluation_dataset` element.

    Args:
      element: the view, with its net-frame `object_to_gravity`, `center`,
        `scale`, `status` and `labels`.
      padding: the model's cube is `[-(1 + padding) / 2, ...]^3`.

    Returns:
      The region's closed mesh in the view's net frame, empty where the
      view has no uncertain label ("handle_visible", too few poses).
    """
    if element["status"] != "ok" or not np.any(
        np.asarray(element["labels"]) == uncertain.UNCERTAIN):
      return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64),
                             process=False)
    region, grid, centre = self.canonical_region(int(element["view"]))
    gravity = np.asarray(element["object_to_gravity"], np.float64)
    scale = float(element["scale"])
    # Canonical grid frame (centred on the cube) -> gravity -> net frame
    # (`frames.to_net`), as one affine.
    to_net = np.diag([1.0 / scale] * 3 + [1.0])
    to_net[:3, 3] = -np.asarray(element["center"], np.float64) / scale
    shift = np.eye(4)
    shift[:3, 3] = centre
    affine = to_net @ gravity @ shift
    axis = grid.axis().astype(np.float64)
    nodes = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1)
    net = nodes @ affine[:3, :3].T + affine[:3, 3]
    region = region & queries.cube_mask(net, padding)
    return marching.extract_mesh(region.astype(np.float32), 0.5,
                                 padding=grid.padding, affine=affine)

