"""Pure, jitted occupancy queries of any model that follows the protocol.

The model protocol (ConvONet, the MC-dropout and VAE voxel nets):

  * `encode(self, cloud: PointCloud, *, key=None) -> FeatureField`; a
    stochastic model draws its dropout masks or latents from `key`, and
    `key=None` means the deterministic (mean) pass;
  * `decode(self, field: FeatureField, points) -> logits`, with points
    `(b, m, 3)` and logits `(b, m)` (binary) or `(b, m, 3)` (trinary: free,
    occupied, uncertain);
  * attributes `num_classes` (1 or 3) and `padding`;
  * optionally `decode_lattice(self, field, lattice: Lattice) -> logits`,
    `(b, M)` or `(b, M, 3)`, equal to `decode` at `lattice.points()` but
    faster (ConvONet samples its features once per axis). Without it a
    lattice query decodes the lattice's points.

`logits` (and so every field built on it: `methods`, the transforms of
`jaxsc.uncertainty`) also takes a `Lattice` in place of points and returns
the outputs at its points, `(b, M, ...)`, x slowest; `logits_and_grad` and
`sample` take points only.

`occupancy_functions(model)` splits the model once and returns jitted pure
functions of `(params, ...)` that `nnx.merge` inside, so `jax.grad`,
`jax.vmap` and sharding apply to them as to any JAX function. Each compiles
once per input shape (and once more for `key=None` against a key).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp

from jaxsc.types import FeatureField, Lattice, PointCloud
from jaxsc.uncertainty import measures, transforms

if TYPE_CHECKING:
  from flax import nnx


@dataclasses.dataclass(frozen=True)
class OccupancyFunctions:
  """Jitted pure queries of one model architecture.

  Attributes:
    encode: `(params, cloud, key=None) -> FeatureField`.
    logits: `(params, field, points) -> logits`, points `(b, m, 3)` or a
      `Lattice` of `m` points, logits `(b, m)` or `(b, m, 3)`.
    logits_and_grad: `(params, field, points, of="logit", class_index=1)
      -> (logits, grad)`, grad `(b, m, 3)`: the exact gradient wrt the query
      points of the occupancy logit (`of="logit"`) or probability
      (`of="prob"`). For trinary models the scalar is class `class_index`
      against the rest: `l_c - logsumexp(others)`, or its softmax
      probability.
    sample: `(params, cloud, points, keys) -> (mean, var)`: probabilities
      of `s` stochastic passes, keys `(s,)`; mean and unbiased variance over
      the passes, `(b, m)` or `(b, m, 3)`.
    num_classes: 1 (binary) or 3 (trinary).
    padding: the model's padding; its cube is `[-(1+p)/2, (1+p)/2]^3`.
  """

  encode: Callable[..., FeatureField]
  logits: Callable[..., jax.Array]
  logits_and_grad: Callable[..., tuple[jax.Array, jax.Array]]
  sample: Callable[..., tuple[jax.Array, jax.Array]]
  num_classes: int
  padding: float


def map_chunks(fn: Callable[[jax.Array], Any], points: jax.Array,
               chunk_size: int | None) -> Any:
  """Applies a per-point function to chunks of points, one after another.

  Pointwise decoders run faster on chunks of a few thousand points: their
  activations and gathered corner features stay in cache between layers
  instead of streaming through memory once per layer.

  Args:
    fn: `(b, c, 3) -> pytree of (b, c, ...)` arrays, independent per point.
    points: `(b, m, 3)` query points.
    chunk_size: points per chunk; None or m <= chunk_size calls fn once.
      The last chunk is padded by repeating the last point.

  Returns:
    fn's outputs for all m points, `(b, m, ...)`.
  """
  b, m, _ = points.shape
  if chunk_size is None or m <= chunk_size:
    return fn(points)
  count = -(-m // chunk_size)
  padded = jnp.pad(points, ((0, 0), (0, count * chunk_size - m), (0, 0)),
                   mode="edge")
  chunks = jnp.moveaxis(padded.reshape(b, count, chunk_size, 3), 1, 0)
  out = jax.lax.map(fn, chunks)
  return jax.tree.map(
    lambda y: jnp.moveaxis(y, 0, 1).reshape(
      (b, count * chunk_size) + y.shape[3:])[:, :m], out)


def _edge_blocks(values: jax.Array, size: int) -> jax.Array:
  """`(n,)` -> `(ceil(n / size), size)`, padded by repeating the last."""
  count = -(-values.shape[0] // size)
  return jnp.pad(values, (0, count * size - values.shape[0]),
                 mode="edge").reshape(count, size)


def map_lattice(fn: Callable[[Lattice], Any], lattice: Lattice,
                chunk_size: int | None) -> Any:
  """Applies a lattice function to sub-lattices, one after another.

  The lattice is cut into blocks of whole x-slices or, when a slice holds
  more than `chunk_size` points, of rows of one slice (the chunks of
  `map_chunks`, for the same reason).

  Args:
    fn: `Lattice -> pytree of (b, M', ...)` arrays, independent per point.
    lattice: the query axes, `M` points.
    chunk_size: points per block; None or M <= chunk_size calls fn once.

  Returns:
    fn's outputs for all `M` points, `(b, M, ...)`, x slowest.
  """
  mx, my, mz = lattice.shape
  if chunk_size is None or lattice.num_points <= chunk_size:
    return fn(lattice)
  kx = max(1, min(mx, chunk_size // (my * mz)))
  ky = my if kx > 1 else max(1, min(my, chunk_size // mz))
  xs, ys = _edge_blocks(lattice.x, kx), _edge_blocks(lattice.y, ky)
  nbx, nby = xs.shape[0], ys.shape[0]
  blocks = (jnp.repeat(xs, nby, axis=0), jnp.tile(ys, (nbx, 1)))
  out = jax.lax.map(lambda xy: fn(Lattice(xy[0], xy[1], lattice.z)),
                    blocks)

  def gather(y):
    # (nbx * nby, b, kx * ky * mz, ...) -> (b, mx * my * mz, ...)
    rest = y.shape[3:]
    y = y.reshape((nbx, nby, y.shape[1], kx, ky, mz) + rest)
    y = jnp.moveaxis(y, 2, 0).swapaxes(2, 3)
    y = y.reshape((y.shape[0], nbx * kx, nby * ky, mz) + rest)
    return y[:, :mx, :my].reshape((y.shape[0], -1) + rest)

  return jax.tree.map(gather, out)


def occupancy_functions(
  model: nnx.Module, *, chunk_size: int | None = 4096,
) -> tuple[OccupancyFunctions, nnx.State]:
  """Splits a model once and builds its jitted pure query functions.

  Args:
    model: any module of the protocol in this module's docstring.
    chunk_size: query points decoded at a time. For points, over the
      whole batch (`map_chunks` takes `chunk_size // b` points of each of
      the `b` shapes, `sample` of each pass too); for a `Lattice`, per
      shape (a block's sampling has fixed costs: thinner blocks for more
      shapes measured slower here). Results do not depend on it. None
      decodes all points at once.

  Returns:
    `(functions, params)`: the queries and the model state to pass to them.
  """
  # Here, not at the top: `with_flat_params` queries of stored programs
  # run in processes that never import flax.
  from flax import nnx

  if chunk_size is not None and chunk_size < 1:
    raise ValueError(f"chunk_size must be >= 1 or None, got {chunk_size}")
  for name in ("encode", "decode", "num_classes", "padding"):
    if not hasattr(model, name):
      raise TypeError(f"model {type(model).__name__} lacks {name!r} of the "
                      "occupancy model protocol")
  graphdef, params = nnx.split(model)
  num_classes = int(model.num_classes)

  def per_shape(count: int) -> int | None:
    # The activations of a whole step stay in cache however many shapes
    # (or stochastic passes) share it.
    return None if chunk_size is None else max(1, chunk_size // count)

  def encode(params, cloud: PointCloud, key=None) -> FeatureField:
    return nnx.merge(graphdef, params).encode(cloud, key=key)

  def logits(params, field: FeatureField, points) -> jax.Array:
    model = nnx.merge(graphdef, params)
    batch = jax.tree.leaves(field)[0].shape[0]
    if not isinstance(points, Lattice):
      return map_chunks(lambda p: model.decode(field, p), points,
                        per_shape(batch))
    if hasattr(model, "decode_lattice"):
      return map_lattice(lambda lat: model.decode_lattice(field, lat),
                         points, chunk_size)
    return map_chunks(lambda p: model.decode(field, p),
                      points.points(xnp=jnp, batch=batch), per_shape(batch))

  def logits_and_grad(params, field, points, of="logit", class_index=1):
    decode = nnx.merge(graphdef, params).decode
    chunk = transforms.value_and_grad(
      lambda p: decode(field, p), of=of,
      class_index=None if num_classes == 1 else class_index)
    return map_chunks(chunk, points, per_shape(points.shape[0]))

  def sample(params, cloud: PointCloud, points, keys):
    model = nnx.merge(graphdef, params)
    if keys.shape[0] < 2:
      raise ValueError(f"keys must hold at least 2 keys, got {keys.shape[0]}")

    def one(key):
      field = model.encode(cloud, key=key)
      return map_chunks(lambda p: model.decode(field, p), points,
                        per_shape(keys.shape[0] * points.shape[0]))

    return measures.probability_moments(jax.vmap(one)(keys), num_classes,
                                        xnp=jnp)

  functions = OccupancyFunctions(
    encode=jax.jit(encode),
    logits=jax.jit(logits),
    logits_and_grad=jax.jit(logits_and_grad,
                            static_argnames=("of", "class_index")),
    sample=jax.jit(sample),
    num_classes=num_classes,
    padding=float(model.padding),
  )
  return functions, params


def with_flat_params(build: Callable[[], tuple[OccupancyFunctions, Any]],
                     num_classes: int, padding: float
                     ) -> OccupancyFunctions:
  """The queries of `build()`'s functions, taking the parameters as the
  tuple of their leaves (in `jax.tree.leaves(params)` order) as well as
  the state itself.

  A program stored by `jaxsc.completion.programs` is called with its
  arguments' leaves; with the parameters a plain tuple, its signature names
  no flax type, and a process whose programs are all stored never builds
  the model. `build` (returning `occupancy_functions`' pair) runs once, on
  the first query that traces.

  Args:
    build: builds the model's `(functions, params)`.
    num_classes: the model's, known without building it.
    padding: likewise.

  Returns:
    `OccupancyFunctions` of `(params, ...)`, params a tuple of `L` arrays
    or the state; the same outputs as `build()[0]`'s.
  """
  built = functools.cache(build)

  def state(params):
    if not isinstance(params, tuple):
      return params
    reference = built()[1]
    return jax.tree.unflatten(jax.tree.structure(reference), params)

  def query(name: str) -> Callable:
    def call(params, *args, **kwargs):
      return getattr(built()[0], name)(state(params), *args, **kwargs)

    return call

  return OccupancyFunctions(
    encode=query("encode"), logits=query("logits"),
    logits_and_grad=query("logits_and_grad"), sample=query("sample"),
    num_classes=int(num_classes), padding=float(padding))
