"""Query points: where occupancy labels are known, per object.

Queries live in the canonical object frame (z up, unit max extent), one set
per object: occupancy is a property of the object, so all its views share
the points and only the per-view uncertain bits differ (`uncertain.py`).
The pipeline maps them to each view's net frame and crops them to the net
cube, as the official code crops its canonical samples (method brief §2).

Two kinds of points, marked by `QueryKind`:

- **uniform**: uniform in nested cubes centred on the object (half-widths
  0.55, 1.1 and 2.5 by default). The inner cube is the official code's
  `uniform_random` box (the unit object plus 10 % padding) and carries most
  points, where occupied and uncertain labels are; the outer cubes play the
  role of its `uniform_sphere` files, so that every net cube
  ([-1.25, 1.25]^3 times the input's extent, anywhere around the object, in
  any yaw; at most ~2.1 canonical units out) is covered without a gap;
  65-85 % of the uniform points land in a view's cube. Training and
  evaluation use these, as the paper's configs do: metrics count uniform
  samples, and the trinary head must see the uncertain region at its true
  volume share.
- **surface**: mesh surface samples moved by isotropic Gaussian offsets of a
  few scales (the official `surface_random`). Stored for near-surface
  training and for surface metrics; the pipeline skips them unless asked.
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np
import trimesh


class QueryKind(enum.IntEnum):
  """What distribution a query point was drawn from."""

  UNIFORM = 0
  SURFACE = 1


@dataclasses.dataclass(frozen=True)
class QueryConfig:
  """How many query points of which kind, in canonical object units.

  Attributes:
    num_uniform: uniform points in all (the paper stores 100k per file).
    cubes: `(half_width, fraction)` of the nested cubes; fractions sum to 1.
    num_surface: near-surface points.
    surface_sigmas: std of the Gaussian offsets; equal shares per sigma.
  """

  num_uniform: int = 100_000
  cubes: tuple[tuple[float, float], ...] = ((0.55, 0.45), (1.1, 0.35),
                                            (2.5, 0.2))
  num_surface: int = 25_000
  surface_sigmas: tuple[float, ...] = (0.005, 0.01, 0.02, 0.05)

  def __post_init__(self):
    if self.num_uniform < 1 or self.num_surface < 0:
      raise ValueError(f"QueryConfig: num_uniform must be >= 1 and "
                       f"num_surface >= 0, got {self.num_uniform}, "
                       f"{self.num_surface}")
    if not self.cubes or any(w <= 0 or f <= 0 for w, f in self.cubes):
      raise ValueError(f"QueryConfig.cubes needs positive half-widths and "
                       f"fractions, got {self.cubes}")
    if abs(sum(f for _, f in self.cubes) - 1.0) > 1e-6:
      raise ValueError(f"QueryConfig.cubes fractions must sum to 1, got "
                       f"{self.cubes}")
    if self.num_surface and not self.surface_sigmas:
      raise ValueError("QueryConfig.surface_sigmas is empty")

  @property
  def num_queries(self) -> int:
    """All stored points per object."""
    return self.num_uniform + self.num_surface


def _split_count(total: int, fractions: list[float]) -> list[int]:
  """Integer counts proportional to `fractions`, summing to `total`."""
  counts = [int(np.floor(total * f)) for f in fractions]
  counts[0] += total - sum(counts)
  return counts


def sample_uniform(rng: np.random.Generator, num: int,
                   cubes: tuple[tuple[float, float], ...]) -> np.ndarray:
  """Uniform points in nested cubes about the origin.

  Args:
    rng: random generator.
    num: number of points.
    cubes: `(half_width, fraction)` pairs.

  Returns:
    `(num, 3)` float32 points.
  """
  counts = _split_count(num, [f for _, f in cubes])
  parts = [rng.uniform(-w, w, size=(c, 3)) for (w, _), c in zip(
    cubes, counts, strict=True)]
  return np.concatenate(parts).astype(np.float32)


def sample_near_surface(mesh: trimesh.Trimesh, rng: np.random.Generator,
                        num: int, sigmas: tuple[float, ...]) -> np.ndarray:
  """Surface samples displaced by isotropic Gaussian noise.

  Args:
    mesh: the object in the canonical frame.
    rng: random generator.
    num: number of points.
    sigmas: noise scales, in canonical units; equal shares.

  Returns:
    `(num, 3)` float32 points.
  """
  if num == 0:
    return np.zeros((0, 3), np.float32)
  surface = _sample_surface(mesh, rng, num)
  counts = _split_count(num, [1.0 / len(sigmas)] * len(sigmas))
  scale = np.repeat(np.asarray(sigmas, np.float64), counts)[:, None]
  return (surface + scale * rng.normal(size=(num, 3))).astype(np.float32)


def _sample_surface(mesh: trimesh.Trimesh, rng: np.random.Generator,
                    num: int) -> np.ndarray:
  """Area-uniform surface points from our generator (trimesh's own sampler
  draws from a global seed)."""
  areas = mesh.area_faces
  face = rng.choice(len(areas), size=num, p=areas / areas.sum())
  u, v = rng.random((2, num))
  flip = u + v > 1
  u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
  tri = mesh.triangles[face]
  return (tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0])
          + v[:, None] * (tri[:, 2] - tri[:, 0]))


def sample_queries(mesh: trimesh.Trimesh, rng: np.random.Generator,
                   config: QueryConfig = QueryConfig()
                   ) -> tuple[np.ndarray, np.ndarray]:
  """All query points of one object, uniform ones first.

  Args:
    mesh: the object in the canonical frame.
    rng: random generator.
    config: counts and distributions.

  Returns:
    points: `(m, 3)` float32 canonical points, m = `config.num_queries`.
    kinds: `(m,)` uint8 `QueryKind` of each point.
  """
  uniform = sample_uniform(rng, config.num_uniform, config.cubes)
  surface = sample_near_surface(mesh, rng, config.num_surface,
                                config.surface_sigmas)
  kinds = np.concatenate([
    np.full(len(uniform), QueryKind.UNIFORM, np.uint8),
    np.full(len(surface), QueryKind.SURFACE, np.uint8)])
  return np.concatenate([uniform, surface]), kinds


def cube_mask(points: np.ndarray, padding: float = 1.5) -> np.ndarray:
  """Which net-frame points lie in the model's cube.

  Args:
    points: `(..., 3)` net-frame points.
    padding: the cube is `[-(1 + padding) / 2, (1 + padding) / 2]^3`
      (CONVENTIONS.md: 1.5, i.e. [-1.25, 1.25]).

  Returns:
    `(...,)` bool.
  """
  half = 0.5 * (1.0 + padding)
  return np.all(np.abs(points) <= half, axis=-1)
