"""Tests of ConvONet (grid and tri-plane) against a numpy forward pass."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxsc.models import decoder, factory, occupancy
from jaxsc.types import FeatureField, PointCloud

TINY = {"hidden_dim": 4, "feature_dim": 4, "num_blocks": 3,
        "unet_channels": (4, 8), "unet_groups": 2, "unet_depth": 2,
        "unet_start": 4}
PLANE_AXES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


def tiny_model(arch, num_classes=1, kind="mugs", seed=0):
  """A tiny ConvONet with every parameter random (none zero or one).

  Built abstractly and filled from numpy, which skips compiling a random
  initialiser per parameter shape.
  """
  config = {"arch": arch, "num_classes": num_classes, "decoder": kind,
            "grid_resolution": 4, "plane_resolution": 4, "sizes": TINY}
  abstract = factory.abstract_model(config)
  graphdef, state = nnx.split(abstract)
  rng = np.random.default_rng(seed)
  state = jax.tree.map(
    lambda x: jnp.asarray(0.5 * rng.standard_normal(x.shape), x.dtype), state)
  return nnx.merge(graphdef, state)


def jitted(model):
  """`(cloud, queries) -> logits` through the jitted pure functions."""
  fns, params = occupancy.occupancy_functions(model)
  return lambda cloud, q: fns.logits(params, fns.encode(params, cloud), q)


def assert_close(actual, expected, rtol=1e-5):
  """Close relative to the largest magnitude (random weights give large
  logits, and float32 error grows with them)."""
  expected = np.asarray(expected)
  np.testing.assert_allclose(actual, expected, rtol=rtol,
                             atol=rtol * np.max(np.abs(expected)))


def params_of(model):
  return jax.tree.map(lambda x: np.asarray(x, np.float64),
                      nnx.to_pure_dict(nnx.state(model)))


# ---- numpy reference of the whole network --------------------------------

def relu(x):
  return np.maximum(x, 0.0)


def dense(p, x):
  return x @ p["kernel"] + p.get("bias", 0.0)


def block(p, x):
  h = dense(p["fc_1"], relu(dense(p["fc_0"], relu(x))))
  return h + (dense(p["shortcut"], x) if "shortcut" in p else x)


def conv(p, x):
  kernel = p["kernel"]
  if kernel.shape[0] == 1:
    return dense({"kernel": kernel.reshape(kernel.shape[-2:]),
                  **({"bias": p["bias"]} if "bias" in p else {})}, x)
  d = x.ndim - 1
  xp = np.pad(x, [(1, 1)] * d + [(0, 0)])
  out = np.zeros(x.shape[:-1] + kernel.shape[-1:])
  for tap in itertools.product(range(3), repeat=d):
    window = tuple(slice(t, t + n) for t, n in zip(tap, x.shape[:-1],
                                                   strict=True))
    out += xp[window] @ kernel[tap]
  return out + p.get("bias", 0.0)


def group_norm(p, x, groups):
  c = x.shape[-1]
  groups = 1 if c < groups else groups
  g = x.reshape(-1, groups, c // groups)
  g = (g - g.mean(axis=(0, 2))[None, :, None]) / np.sqrt(
    g.var(axis=(0, 2))[None, :, None] + 1e-5)
  return g.reshape(x.shape) * p["scale"] + p["bias"]


def pool(x):
  d = x.ndim - 1
  out = np.full(tuple(n // 2 for n in x.shape[:-1]) + x.shape[-1:], -np.inf)
  for tap in itertools.product(range(2), repeat=d):
    out = np.maximum(out, x[tuple(slice(t, None, 2) for t in tap)])
  return out


def upsample(x):
  """Torch linear x2 upsampling (align_corners=False), axis by axis."""
  for axis in range(x.ndim - 1):
    n = x.shape[axis]
    src = np.maximum((np.arange(2 * n) + 0.5) / 2 - 0.5, 0.0)
    low = np.floor(src).astype(int)
    w = (src - low).reshape([-1 if a == axis else 1 for a in range(x.ndim)])
    x = (np.take(x, low, axis) * (1 - w)
         + np.take(x, np.minimum(low + 1, n - 1), axis) * w)
  return x


def unet3d(p, x, groups):
  def double(q, x):
    for unit in ("first", "second"):
      x = relu(conv(q[unit]["conv"], group_norm(q[unit]["norm"], x, groups)))
    return x
  skips = []
  for level in range(len(p["encoders"])):
    x = double(p["encoders"][level], pool(x) if level else x)
    skips.append(x)
  for level in range(len(p["decoders"])):
    skip = skips[-2 - level]
    x = double(p["decoders"][level],
               np.concatenate([skip, upsample(x)], axis=-1))
  return conv(p["final"], x)


def unet2d(p, x):
  def double(q, x):
    return relu(conv(q["conv_2"], relu(conv(q["conv_1"], x))))
  skips = []
  for level in range(len(p["downs"])):
    x = double(p["downs"][level], pool(x) if level else x)
    skips.append(x)
  for level in range(len(p["ups"])):
    q = p["ups"][level]
    r, c = x.shape[0], q["up"]["kernel"].shape[-1]
    up = np.zeros((2 * r, 2 * r, c))
    for a, b in itertools.product(range(2), repeat=2):
      up[a::2, b::2] = x @ q["up"]["kernel"][a, b] + q["up"]["bias"]
    x = double(q["convs"], np.concatenate([up, skips[-2 - level]], -1))
  return conv(p["final"], x)


def cells_of(unit, r):
  return np.clip(np.floor(unit * r).astype(int), 0, r - 1)


def pointnet(p, points, cell_sets):
  """cell_sets: list of (n, d) integer cells, pooled maxima are summed."""
  net = block(p["blocks"][0], dense(p["fc_pos"], points))
  for i in range(1, len(p["blocks"])):
    pooled = np.zeros_like(net)
    for cells in cell_sets:
      keys = [tuple(c) for c in cells]
      for j, key in enumerate(keys):
        same = [k == key for k in keys]
        pooled[j] += net[same].max(axis=0)
    net = block(p["blocks"][i], np.concatenate([net, pooled], -1))
  return dense(p["fc_c"], relu(net))


def scatter_mean(features, cells, r):
  d = cells.shape[-1]
  out = np.zeros((r,) * d + features.shape[-1:])
  count = np.zeros((r,) * d)
  for f, cell in zip(features, cells, strict=True):
    out[tuple(cell[::-1])] += f  # grids (z, y, x), planes "ab" (b, a)
    count[tuple(cell[::-1])] += 1
  return out / np.maximum(count, 1)[..., None]


def interpolate(features, unit):
  d = unit.shape[-1]
  r = features.shape[0]
  out = np.zeros((len(unit), features.shape[-1]))
  for i, point in enumerate(unit):
    u = point * (r - 1)
    low = np.floor(u).astype(int)
    for offset in itertools.product((0, 1), repeat=d):
      corner = low + np.array(offset)
      if np.all((corner >= 0) & (corner <= r - 1)):
        w = np.prod(np.where(offset, u - low, 1 - (u - low)))
        out[i] += w * features[tuple(corner[::-1])]
  return out


def reference_forward(p, points, queries, layout, padding=1.5, r=4):
  """Logits of one cloud (n, 3) at queries (m, 3), all numpy."""
  unit = points / (1 + padding) + 0.5
  enc = p["encoder"]
  if layout == "grid":
    cells = cells_of(unit, r)
    feats = pointnet(enc["pointnet"], points, [cells])
    fields = {"grid": unet3d(enc["unet"], scatter_mean(feats, cells, r),
                             TINY["unet_groups"])}
  else:
    cells = {k: cells_of(unit[:, list(a)], r) for k, a in PLANE_AXES.items()}
    feats = pointnet(enc["pointnet"], points, list(cells.values()))
    fields = {k: unet2d(enc["unet"], scatter_mean(feats, cells[k], r))
              for k in PLANE_AXES}
  qunit = queries / (1 + padding) + 0.5
  feature = sum(interpolate(v, qunit if k == "grid" else
                            qunit[:, list(PLANE_AXES[k])])
                for k, v in fields.items())
  dec = p["decoder"]
  net = dense(dec["fc_p"], queries)
  for i in range(len(dec["blocks"])):
    add = dense(dec["fc_c"][i], feature) if "fc_c" in dec else feature
    net = block(dec["blocks"][i], net + add)
  out = dense(dec["fc_out"], relu(net))
  return out[:, 0] if out.shape[-1] == 1 else out


# ---- tests ---------------------------------------------------------------

def random_inputs(seed=0, b=2, n=18, m=9):
  rng = np.random.default_rng(seed)
  points = rng.uniform(-1.0, 1.0, (b, n, 3)).astype(np.float32)
  queries = rng.uniform(-1.4, 1.4, (b, m, 3)).astype(np.float32)
  return points, queries


@pytest.mark.parametrize("arch,layout,num_classes,kind", [
  ("conv_onet_grid", "grid", 1, "mugs"),
  ("conv_onet_grid", "grid", 3, "original"),
  ("conv_onet_3plane", "planes", 1, "original"),
])
def test_forward_matches_numpy(arch, layout, num_classes, kind):
  model = tiny_model(arch, num_classes, kind)
  points, queries = random_inputs()
  logits = jitted(model)(PointCloud.from_points(jnp.asarray(points)),
                         jnp.asarray(queries))
  p = params_of(model)
  for b in range(points.shape[0]):
    expected = reference_forward(p, points[b].astype(np.float64),
                                 queries[b].astype(np.float64), layout)
    assert_close(logits[b], expected, rtol=1e-4)


def count(config):
  abstract = factory.abstract_model(config)
  return sum(x.size for x in jax.tree.leaves(nnx.state(abstract)))


def test_parameter_counts_match_the_paper_model():
  assert count({"arch": "conv_onet_grid"}) == 1_063_265
  assert count({"arch": "conv_onet_grid", "num_classes": 3}) == 1_063_331
  # The original LocalDecoder adds five 32x32 feature projections.
  assert count({"arch": "conv_onet_grid", "decoder": "original"}) == (
    1_063_265 + 5 * (32 * 32 + 32))


@pytest.mark.parametrize("arch", ["conv_onet_grid", "conv_onet_3plane"])
def test_permuted_and_padded_points_change_nothing(arch):
  forward = jitted(tiny_model(arch))
  points, queries = random_inputs(seed=1, b=1, n=30)
  q = jnp.asarray(queries)
  expected = forward(PointCloud.from_points(jnp.asarray(points)), q)
  perm = np.random.default_rng(2).permutation(30)
  permuted = forward(PointCloud.from_points(jnp.asarray(points[:, perm])), q)
  # Padded rows hold NaN and in-cube points; the mask must hide both.
  pad = np.full((1, 12, 3), np.nan, np.float32)
  pad[:, ::2] = 0.3
  padded_points = np.concatenate([points, pad], axis=1)
  mask = np.arange(42)[None, :] < 30
  padded = forward(PointCloud(points=jnp.asarray(padded_points),
                              mask=jnp.asarray(mask)), q)
  assert_close(permuted, expected)
  assert_close(padded, expected)


def test_padded_nan_rows_give_finite_parameter_gradients():
  model = tiny_model("conv_onet_grid")
  points, queries = random_inputs(seed=3, b=1, n=10)
  mask = jnp.asarray(np.arange(10)[None, :] < 7)
  # Second path: the same rows masked but finite (in-cube points), which
  # the forward ignores too; same shapes, so one compilation serves both.
  finite = PointCloud(points=jnp.asarray(points), mask=mask)
  points[0, 7:] = np.nan
  cloud = PointCloud(points=jnp.asarray(points), mask=mask)
  graphdef, state = nnx.split(model)

  def loss(state, cloud):
    m = nnx.merge(graphdef, state)
    return jnp.sum(m.decode(m.encode(cloud), jnp.asarray(queries)))

  grad = jax.jit(jax.grad(loss))
  grads = grad(state, cloud)
  assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree.leaves(grads))
  jax.tree.map(assert_close, grads, grad(state, finite))


def test_batch_equals_separate_clouds():
  forward = jitted(tiny_model("conv_onet_3plane", num_classes=3))
  points, queries = random_inputs(seed=4, b=3)
  both = forward(PointCloud.from_points(jnp.asarray(points)),
                 jnp.asarray(queries))
  assert both.shape == (3, 9, 3)
  for b in range(3):
    one = forward(PointCloud.from_points(jnp.asarray(points[b:b + 1])),
                  jnp.asarray(queries[b:b + 1]))
    assert_close(both[b:b + 1], one)


def test_bad_configs_and_inputs_raise_clear_errors():
  with pytest.raises(ValueError, match="config.arch"):
    factory.make_model({"arch": "conv_onet_5plane"}, rngs=nnx.Rngs(0))
  with pytest.raises(ValueError, match="config.decoder"):
    factory.make_model({"arch": "conv_onet_grid", "decoder": "big"},
                       rngs=nnx.Rngs(0))
  with pytest.raises(ValueError, match="config.sizes"):
    factory.make_model({"arch": "conv_onet_grid", "sizes": {"width": 3}},
                       rngs=nnx.Rngs(0))
  with pytest.raises(ValueError, match="feature_dim"):
    decoder.LocalDecoder(feature_dim=8, hidden_dim=4, rngs=nnx.Rngs(0))
  fns, params = occupancy.occupancy_functions(tiny_model("conv_onet_grid"))
  with pytest.raises(ValueError, match="cloud.points"):
    fns.encode(params, PointCloud.from_points(jnp.zeros((5, 3))))
  field = jax.eval_shape(fns.encode, params,
                         PointCloud.from_points(jnp.zeros((1, 5, 3))))
  with pytest.raises(ValueError, match="points must be"):
    jax.eval_shape(fns.logits, params, field, jnp.zeros((1, 5, 2)))


@pytest.mark.parametrize("planes", [("xz",), ("xy", "yz"),
                                    ("xy", "xz", "yz")])
def test_lattice_features_equal_point_features_for_any_planes(planes):
  rng = np.random.default_rng(5)
  field = FeatureField(**{p: jnp.asarray(rng.standard_normal((2, 6, 6, 3)),
                                         jnp.float32) for p in planes})
  axes = [rng.uniform(-0.3, 1.3, n).astype(np.float32) for n in (4, 3, 5)]
  got = decoder.sample_field_lattice(field, *axes)
  grids = np.meshgrid(*axes, indexing="ij")
  unit = np.broadcast_to(np.stack(grids, -1).reshape(1, -1, 3), (2, 60, 3))
  want = decoder.sample_field(field, jnp.asarray(unit))
  assert got.shape == (2, 4, 3, 5, 3)
  np.testing.assert_allclose(np.asarray(got).reshape(2, 60, 3), want,
                             atol=1e-5)
