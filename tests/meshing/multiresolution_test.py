"""Multiresolution evaluation reproduces the dense grid's surface."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import absltest

from jaxsc.evaluation import metrics
from jaxsc.meshing import grid, marching, multiresolution
from jaxsc.uncertainty import measures, rules, transforms


def _counting(fn, traces):
  def traced(points):
    traces.append(points.shape)
    return fn(points)

  return jax.jit(traced)


def _sphere(points, radius=0.75):
  return 20.0 * (radius - jnp.linalg.norm(points, axis=-1))


def _trinary(points):
  """Free / occupied / uncertain logits: a ball with a blob beside it."""
  body = _sphere(points, 0.5)
  blob = 8.0 * (0.3 - jnp.linalg.norm(points - jnp.array([[0.85, 0, 0]]),
                                      axis=-1))
  return jnp.stack([jnp.zeros_like(body), body, blob], axis=-1)


def _vertex_chamfer(a, b):
  return metrics.chamfer_l1_points(a.vertices, b.vertices, np.zeros(3), 1.0)


class MultiresTest(absltest.TestCase):

  @classmethod
  def setUpClass(cls):
    super().setUpClass()
    cls.traces = []
    cls.fn = _counting(_sphere, cls.traces)
    cls.dense = grid.evaluate_grid(cls.fn, resolution=128, chunk_size=16384)
    cls.multi = multiresolution.evaluate_multires(cls.fn, 0.0,
                                                  chunk_size=16384)

  def test_same_surface_as_dense_for_a_fifth_of_the_points(self):
    self.assertLessEqual(self.multi.num_evaluated, 0.2 * 128**3)
    dense_mesh = marching.extract_mesh(self.dense, 0.0)
    multi_mesh = marching.extract_mesh(self.multi.values, 0.0)
    self.assertLessEqual(_vertex_chamfer(dense_mesh, multi_mesh), 1e-3)
    self.assertTrue(multi_mesh.is_watertight)

  def test_evaluated_values_are_the_dense_values(self):
    np.testing.assert_array_equal(self.multi.values[self.multi.evaluated],
                                  self.dense[self.multi.evaluated])
    # Interpolated values keep the dense grid's side of the level.
    np.testing.assert_array_equal(self.multi.values >= 0, self.dense >= 0)

  def test_given_base_values_give_the_same_grid(self):
    points = multiresolution.base_points(128, 32)
    self.assertEqual(points.shape, (33, 33, 33, 3))
    base = np.asarray(_sphere(points.reshape(-1, 3))).reshape(33, 33, 33)
    calls, fn = [], type(self).fn
    multi = multiresolution.evaluate_multires(
      lambda p: calls.append(p.shape) or fn(p), 0.0, chunk_size=16384,
      base_values=base)
    np.testing.assert_array_equal(multi.values, self.multi.values)
    np.testing.assert_array_equal(multi.evaluated, self.multi.evaluated)
    # The base level (33^3 points, 3 chunks) was not evaluated again.
    without = []
    multiresolution.evaluate_multires(
      lambda p: without.append(p.shape) or fn(p), 0.0, chunk_size=16384)
    self.assertEqual(len(without) - len(calls), 3)
    with self.assertRaisesRegex(ValueError, "base_values must have shape"):
      multiresolution.evaluate_multires(fn, 0.0, base_values=base[1:])

  def test_one_compilation_for_all_levels(self):
    self.assertEqual(self.traces, [(16384, 3)])

  def test_margin_finds_a_rod_thinner_than_a_coarse_cell(self):
    # A rod along z whose axis lies midway between base lattice columns
    # (fine index 66, between 64 and 68): its nearest base points are
    # 2 sqrt(2) voxels away, outside its 1.5-voxel radius.
    g = grid.VoxelGrid(128, 1.5)
    centre = float(g.index_to_points(66))

    def rod(points):
      distance = jnp.linalg.norm(points[..., :2] - centre, axis=-1)
      return 20.0 * (1.5 * g.voxel_size - distance)

    fn = jax.jit(rod)
    dense = grid.evaluate_grid(fn, resolution=128, chunk_size=16384)
    self.assertGreater(int((dense >= 0).sum()), 1000)
    plain = multiresolution.evaluate_multires(fn, 0.0, chunk_size=16384)
    self.assertEqual(int((plain.values >= 0).sum()), 0)
    near = multiresolution.evaluate_multires(fn, 0.0, chunk_size=16384,
                                             margin=1.0)
    np.testing.assert_array_equal(near.values >= 0, dense >= 0)
    self.assertLess(near.num_evaluated, 0.05 * 128**3)
    with self.assertRaisesRegex(ValueError, "margin"):
      multiresolution.evaluate_multires(fn, 0.0, margin=-1.0)

  def test_uncertain_class_of_a_trinary_field(self):
    fn = jax.jit(lambda p: measures.class_vs_rest_logit(_trinary(p), 2,
                                                          xnp=jnp))
    level = float(np.log(0.2 / 0.8))
    dense = grid.evaluate_grid(fn, resolution=64)
    multi = multiresolution.evaluate_multires(fn, level, resolution=64,
                                              base_resolution=16)
    self.assertLess(multi.num_evaluated, 0.5 * 64**3)
    dense_mesh = marching.extract_mesh(dense, level)
    multi_mesh = marching.extract_mesh(multi.values, level)
    self.assertGreater(len(dense_mesh.faces), 1000)
    self.assertLessEqual(_vertex_chamfer(dense_mesh, multi_mesh), 1e-3)

  def test_uncertain_region_of_the_gradient_rule(self):
    def logits_fn(params, field, points):
      # A sharp ball and, beside it, a soft blob peaking at p = 0.2.
      ball = _sphere(points, 0.5)
      centre = jnp.array([0.9, 0.0, 0.0])[None, None]
      blob = field - params * jnp.linalg.norm(points - centre, axis=-1)
      return jnp.maximum(ball, blob)

    grad_fn = transforms.value_and_grad_norm(logits_fn)
    blob_logit = float(measures.logit(0.2))
    stats = jax.jit(lambda p: grad_fn(4.0, blob_logit, p))
    level = float(measures.logit(0.02))
    # The rule's average is the dense grid's, fixed for both evaluations.
    _, norm = grid.evaluate_grid(stats, resolution=64, batch_size=1)
    reference = float(norm.mean())

    @jax.jit
    def field(points):
      logits, norm = stats(points)
      regions = rules.gradient_rule(logits, norm, tau=0.5, tau_u=0.02,
                                    reference=reference, xnp=jnp)
      return rules.masked_field(logits, regions.uncertain, level, xnp=jnp)

    dense = grid.evaluate_grid(field, resolution=64, batch_size=1)[0]
    multi = multiresolution.evaluate_multires(field, level, resolution=64,
                                              base_resolution=16,
                                              batch_size=1)
    self.assertLess(multi.num_evaluated, 0.5 * 64**3)
    dense_mesh = marching.extract_mesh(dense, level)
    self.assertGreater(len(dense_mesh.faces), 1000)
    self.assertGreater(dense_mesh.vertices[:, 0].min(), 0.3)  # blob only
    multi_mesh = marching.extract_mesh(multi.values[0], level)
    self.assertLessEqual(_vertex_chamfer(dense_mesh, multi_mesh), 1e-3)

  def test_batch_refines_each_shape_on_its_own(self):
    radii = jnp.array([0.4, 0.8])
    fn = jax.jit(lambda p: 20.0 * (radii[:, None]
                                   - jnp.linalg.norm(p, axis=-1)))
    multi = multiresolution.evaluate_multires(fn, 0.0, resolution=64,
                                              base_resolution=16,
                                              batch_size=2)
    for b, radius in enumerate((0.4, 0.8)):
      single = multiresolution.evaluate_multires(
        jax.jit(lambda p, r=radius: _sphere(p, r)), 0.0, resolution=64,
        base_resolution=16)
      np.testing.assert_array_equal(multi.evaluated[b], single.evaluated)
      np.testing.assert_allclose(multi.values[b], single.values, atol=1e-5)

  def test_rejects_bad_resolutions(self):
    with pytest.raises(ValueError, match="power of 2"):
      multiresolution.evaluate_multires(self.fn, 0.0, resolution=96)
    with pytest.raises(ValueError, match="dilation"):
      multiresolution.evaluate_multires(self.fn, 0.0, dilation=-1)



@pytest.mark.parametrize("stride", [8, 4, 2])
def test_upsampling_is_the_linear_formula_bit_for_bit(stride):
  # The lattices of a 128^3 grid (every stride-th index plus the last):
  # copied where a fine position is a coarse one, `a + w (b - a)` between,
  # exactly as the device path computes every position.
  coarse = multiresolution.lattice_indices(128, stride)
  fine = multiresolution.lattice_indices(128, stride // 2)
  rng = np.random.default_rng(stride)
  values = rng.standard_normal((2,) + (len(coarse),) * 3).astype(np.float32)
  got = multiresolution._upsample(values, coarse, fine)
  want = values
  for axis in (1, 2, 3):
    left, weight = multiresolution.axis_weights(coarse, fine)
    shape = [1] * 4
    shape[axis] = len(fine)
    w = weight.reshape(shape).astype(np.float32)
    a = np.take(want, left, axis=axis)
    want = a + w * (np.take(want, left + 1, axis=axis) - a)
  np.testing.assert_array_equal(got, want)


def test_packed_rows_give_the_padded_batchs_values():
  # Three spheres of different sizes, so that the shapes refine very
  # different numbers of points; one shape's rows per call or several.
  radii = np.array([0.2, 0.45, 0.7], np.float32)

  def fn(points):  # (b, c, 3) -> (b, c)
    return 10.0 * (radii[:, None] - np.linalg.norm(points, axis=-1))

  calls = []

  def row_fn(points, shapes):
    calls.append(np.asarray(shapes))
    return 10.0 * (radii[shapes][:, None] - np.linalg.norm(points, axis=-1))

  for chunk_size in (512, 4096):
    padded = multiresolution.evaluate_multires(
      fn, 0.0, resolution=64, base_resolution=16, padding=0.1,
      chunk_size=chunk_size, batch_size=3)
    calls.clear()
    packed = multiresolution.evaluate_multires(
      fn, 0.0, resolution=64, base_resolution=16, padding=0.1,
      chunk_size=chunk_size, batch_size=3, row_fn=row_fn)
    np.testing.assert_array_equal(packed.values, padded.values)
    np.testing.assert_array_equal(packed.evaluated, padded.evaluated)
    # Rows of one call mix shapes; the largest sphere fills most rows.
    assert all(len(c) == 3 for c in calls)
    owners = np.concatenate(calls)
    assert np.bincount(owners, minlength=3)[2] > np.bincount(owners)[0]

@pytest.mark.parametrize("packed", [False, True])
def test_fields_refined_together_are_each_refined_alone(packed):
  # Two fields of one call (a ball and an offset blob, partly overlapping)
  # over a batch of two scales: each field's values and evaluated points
  # are those of its own refinement, and each level evaluates the union
  # of the two fields' points once.
  scales = np.array([1.0, 0.8], np.float32)
  centre = np.array([0.15, 0.0, 0.0], np.float32)

  def ball(points, s):
    return 10.0 * (0.5 * s[:, None] - np.linalg.norm(points, axis=-1))

  def blob(points, s):
    return 6.0 * (0.45 * s[:, None]
                  - np.linalg.norm(points - centre, axis=-1))

  seen = {"together": 0, "alone": 0}

  def counted(fn, key):
    def call(points, *rest):
      seen[key] += points.shape[0] * points.shape[1]
      return fn(points, *rest)

    return call

  def both(points):
    return ball(points, scales), blob(points, scales)

  def rows(points, shapes):
    return ball(points, scales[shapes]), blob(points, scales[shapes])

  common = dict(resolution=64, base_resolution=16, padding=0.1,
                chunk_size=512, batch_size=2)
  together = multiresolution.evaluate_multires_fields(
    counted(both, "together"), (0.0, 1.0), margins=(0.5, 0.0),
    row_fn=counted(rows, "together") if packed else None, **common)
  alone = [
    multiresolution.evaluate_multires(
      counted(lambda p, f=f: f(p, scales), "alone"), level, margin=margin,
      row_fn=counted(lambda p, v, f=f: f(p, scales[v]), "alone")
      if packed else None, **common)
    for f, level, margin in ((ball, 0.0, 0.5), (blob, 1.0, 0.0))]
  for got, want in zip(together, alone, strict=True):
    np.testing.assert_array_equal(got.evaluated, want.evaluated)
    np.testing.assert_array_equal(got.values, want.values)
  # The fields share points: the union costs less than both apart.
  union = together[0].evaluated | together[1].evaluated
  assert union.sum() < 0.95 * sum(g.num_evaluated for g in together)
  assert seen["together"] < 0.95 * seen["alone"]


@pytest.mark.parametrize("rings", [0, 1, 2])
def test_cell_dilation_is_scipys_by_a_cube_per_shape(rings):
  import scipy.ndimage

  rng = np.random.default_rng(rings)
  mask = rng.random((3, 9, 11, 7)) > 0.97
  mask[1, 0, 0, 0] = mask[2, -1, -1, -1] = True  # at the borders
  want = mask if rings == 0 else scipy.ndimage.binary_dilation(
    mask, np.ones((1, 3, 3, 3), bool), iterations=rings)
  np.testing.assert_array_equal(
    multiresolution.dilate_cells(mask, rings), want)


if __name__ == "__main__":
  absltest.main()
