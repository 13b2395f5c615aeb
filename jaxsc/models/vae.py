"""VAE voxel net (PSSNet) and its RealNVP box flow: the second baseline.

PSSNet (Saund & Berenson 2020, as ported by the official code) encodes a
64^3 occupancy grid of the input cloud into a Gaussian posterior over a
200-d latent and decodes a latent into 64^3 occupancy logits. With the
defaults it has 22,465,073 parameters:

  encoder    4 x [pad (0, 1), Conv 2/1, ReLU, MaxPool 2]  1 -> 64 -> 128
             -> 256 -> 512 channels, 64^3 -> 4^3; Linear 32768 -> 2 * 200
  generator  Linear 200 -> 32768, ReLU; 4 x [ConvT 2/2, ReLU]
             512 -> 256 -> 128 -> 64 -> 32, 4^3 -> 64^3;
             pad (0, 1), ConvT 2/1 (PyTorch padding 1) 32 -> 1 logits

The last 24 latent dimensions are the "box" latent. In training they are
replaced by `flow.inverse(bbox)`, the latent of the true bounding box (8
corners, 24 numbers) under a RealNVP flow pretrained on boxes and frozen;
the encoder's box posterior learns to match it (`losses.vae_loss`). At test
time no flow is used: `encode(cloud, key)` samples the whole latent from
the posterior and `key=None` decodes its mean.

RealNVP (dim 24, 8 affine couplings with a [512, 512] ReLU MLP each, a
BatchNorm bijector after couplings 0, 3 and 6, the dimensions reversed
between blocks) has 2,253,136 parameters. `inverse` maps boxes to latents
and `forward` latents to boxes.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx, struct

from jaxsc.geometry import voxels
from jaxsc.models import voxel_layers
from jaxsc.types import FeatureField, PointCloud

# TensorFlow's "SAME" for a kernel of 2: one zero after each spatial axis.
_SAME_2 = ((0, 1),) * 3


@struct.dataclass
class TrainOutputs:
  """What `PSSNet.train_forward` returns for `losses.vae_loss`.

  Attributes:
    logits: `(b, r, r, r)` logits decoded from `z`.
    mean, logvar: `(b, latent)` posterior parameters.
    z: `(b, latent)` the decoded latent: a posterior sample whose last
      `box_latent` dims are the given box latent, if any.
  """

  logits: jax.Array
  mean: jax.Array
  logvar: jax.Array
  z: jax.Array


def reparameterize(key: jax.Array, mean: jax.Array,
                   logvar: jax.Array) -> jax.Array:
  """A sample `mean + exp(logvar / 2) * eps`, `eps ~ N(0, I)`, same shape."""
  eps = jax.random.normal(key, mean.shape, mean.dtype)
  return mean + jnp.exp(0.5 * logvar) * eps


def box_corners(points, mask=None, xnp=np):
  """The 8 corners of the axis-aligned bounding box, flattened.

  Corner order as the official `BoundingBox` transform: (x, y, z) each from
  (min, max), x slowest; the flow's 24 inputs.

  Args:
    points: `(..., n, 3)` points, e.g. the complete surface in the net frame.
    mask: optional `(..., n)` bool, True for real points.
    xnp: `numpy` (data workers) or `jax.numpy`.

  Returns:
    `(..., 24)` corner coordinates.
  """
  if points.ndim < 2 or points.shape[-1] != 3:
    raise ValueError(f"points must be (..., n, 3), got {points.shape}")
  if mask is None:
    low, high = points.min(axis=-2), points.max(axis=-2)
  else:
    m = mask[..., None]
    low = xnp.where(m, points, xnp.inf).min(axis=-2)
    high = xnp.where(m, points, -xnp.inf).max(axis=-2)
  bounds = (low, high)
  corners = [xnp.stack([bounds[i][..., 0], bounds[j][..., 1],
                        bounds[k][..., 2]], axis=-1)
             for i, j, k in itertools.product((0, 1), repeat=3)]
  return xnp.concatenate(corners, axis=-1)


class PSSNet(nnx.Module):
  """The VAE voxel net (module docstring).

  Attributes:
    num_classes: 1, a binary occupancy model.
    padding: the net cube is `[-(1+padding)/2, (1+padding)/2]^3`.
    resolution: voxels per axis of the input and output grids.
    latent: latent dimension.
    box_latent: its last dimensions that encode the bounding box.
  """

  num_classes = 1

  def __init__(self, *, resolution: int = 64,
               channels: tuple[int, ...] = (64, 128, 256, 512),
               generator_channels: tuple[int, ...] = (256, 128, 64, 32),
               latent: int = 200, box_latent: int = 24,
               padding: float = 1.5, rngs: nnx.Rngs):
    """Builds the net.

    Args:
      resolution: voxels per axis, `r`; divisible by `2 ** len(channels)`.
      channels: encoder channels, one stage (and one halving) each.
      generator_channels: outputs of the generator's upsampling stages, as
        many as `channels`.
      latent: latent dimension.
      box_latent: trailing latent dims for the box, in `[0, latent)`.
      padding: the model's padding (1.5 in the official baseline config).
      rngs: initialisation keys; not stored.
    """
    levels = len(channels)
    if len(generator_channels) != levels:
      raise ValueError(f"generator_channels must have {levels} entries "
                       f"like channels, got {generator_channels}")
    if resolution % 2 ** levels:
      raise ValueError(f"resolution must be divisible by {2 ** levels}, "
                       f"got {resolution}")
    if not 0 <= box_latent < latent:
      raise ValueError(f"box_latent must be in [0, {latent}), got "
                       f"{box_latent}")
    self.resolution, self.latent = int(resolution), int(latent)
    self.box_latent, self.padding = int(box_latent), float(padding)
    self.bottom = (resolution // 2 ** levels,) * 3 + (channels[-1],)
    flat = int(np.prod(self.bottom))
    ins = (1,) + tuple(channels[:-1])
    self.encoder_convs = nnx.List([
      voxel_layers.Conv3d(i, o, 2, padding=(0, 1), rngs=rngs)
      for i, o in zip(ins, channels, strict=True)])
    self.to_posterior = voxel_layers.linear(flat, 2 * latent, rngs=rngs)
    self.from_latent = voxel_layers.linear(latent, flat, rngs=rngs)
    ins = (channels[-1],) + tuple(generator_channels[:-1])
    self.generator_convs = nnx.List([
      voxel_layers.ConvTranspose3d(i, o, 2, stride=2, rngs=rngs)
      for i, o in zip(ins, generator_channels, strict=True)])
    # Applied after a (0, 1) pad, which the official code adds to get back
    # to r voxels: (r + 1 - 1) * 1 - 2 + 2.
    self.to_logits = voxel_layers.ConvTranspose3d(
      generator_channels[-1], 1, 2, stride=1, padding=1, rngs=rngs)

  def posterior(self, occupancy: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Posterior `(mean, logvar)`, each `(b, latent)`, of a `(b, r, r, r)`
    input grid (axis order x, y, z)."""
    r = self.resolution
    if occupancy.ndim != 4 or occupancy.shape[1:] != (r, r, r):
      raise ValueError(f"occupancy must be (b, {r}, {r}, {r}), got "
                       f"{occupancy.shape}")
    h = occupancy[..., None]
    for conv in self.encoder_convs:
      h = nnx.max_pool(jax.nn.relu(conv(h)), (2, 2, 2), strides=(2, 2, 2))
    out = self.to_posterior(h.reshape(h.shape[0], -1))
    return out[:, :self.latent], out[:, self.latent:]

  def generate(self, z: jax.Array) -> jax.Array:
    """Logits `(b, r, r, r)` of `(b, latent)` latents."""
    if z.ndim != 2 or z.shape[1] != self.latent:
      raise ValueError(f"z must be (b, {self.latent}), got {z.shape}")
    h = jax.nn.relu(self.from_latent(z)).reshape(z.shape[0], *self.bottom)
    for conv in self.generator_convs:
      h = jax.nn.relu(conv(h))
    h = jnp.pad(h, ((0, 0),) + _SAME_2 + ((0, 0),))
    return self.to_logits(h)[..., 0]

  def __call__(self, occupancy: jax.Array, *,
               key: jax.Array | None = None) -> jax.Array:
    """Logits `(b, r, r, r)` of one posterior sample (`key=None`: mean)."""
    mean, logvar = self.posterior(occupancy)
    z = mean if key is None else reparameterize(key, mean, logvar)
    return self.generate(z)

  def voxelize(self, cloud: PointCloud) -> jax.Array:
    """The `(b, r, r, r)` input occupancy grid of a padded cloud."""
    return voxels.voxelize(cloud.points, cloud.mask, self.resolution,
                           self.padding)

  def encode(self, cloud: PointCloud, *,
             key: jax.Array | None = None) -> FeatureField:
    """Runs the whole net on a cloud (model protocol).

    Args:
      cloud: `(b, n, 3)` padded net-frame points and `(b, n)` mask.
      key: draws z from the posterior (no flow, as the official inference);
        None decodes the posterior mean.

    Returns:
      A `FeatureField` whose `voxels` are the `(b, r, r, r)` logits.
    """
    return FeatureField(voxels=self(self.voxelize(cloud), key=key))

  def decode(self, field: FeatureField, points: jax.Array) -> jax.Array:
    """Logits `(b, m)` at `(b, m, 3)` points: the nearest voxel's.

    Points outside the cube get `voxels.OUTSIDE_LOGIT` (certainly free).
    """
    if field.voxels is None:
      raise ValueError("field.voxels is None; PSSNet.encode fills it")
    return voxels.lookup(field.voxels, points, self.padding)

  def train_forward(self, cloud: PointCloud,
                    box_latent: jax.Array | None = None, *,
                    key: jax.Array) -> TrainOutputs:
    """Training pass: a posterior sample with the true box latent.

    Args:
      cloud: `(b, n, 3)` padded net-frame points and `(b, n)` mask.
      box_latent: `(b, box_latent)` latent of the true box,
        `stop_gradient(flow.inverse(box_corners(...))[0])` of a frozen flow;
        None trains a plain VAE.
      key: reparameterisation key.

    Returns:
      `TrainOutputs` for `losses.vae_loss`.
    """
    mean, logvar = self.posterior(self.voxelize(cloud))
    z = reparameterize(key, mean, logvar)
    if box_latent is not None:
      k = self.box_latent
      if box_latent.shape != (z.shape[0], k):
        raise ValueError(f"box_latent must be ({z.shape[0]}, {k}), got "
                         f"{box_latent.shape}")
      z = jnp.concatenate([z[:, :self.latent - k], box_latent], axis=-1)
    return TrainOutputs(logits=self.generate(z), mean=mean, logvar=logvar,
                        z=z)


class BatchNormBijector(nnx.Module):
  """TensorFlow Probability's BatchNormalization bijector.

  `inverse` (data to latent) normalises, with the batch's statistics in
  training (and updates the running ones) or the running ones otherwise;
  `forward` undoes it with the running statistics. The scale is
  `relu(gamma) + 1e-6` in both directions (the official forward uses raw
  gamma, the same while gamma > 0), so the two stay exact inverses.
  """

  def __init__(self, dim: int, *, momentum: float = 0.99,
               epsilon: float = 1e-3):
    self.gamma = nnx.Param(jnp.ones((dim,), jnp.float32))
    self.beta = nnx.Param(jnp.zeros((dim,), jnp.float32))
    self.mean = nnx.BatchStat(jnp.zeros((dim,), jnp.float32))
    self.var = nnx.BatchStat(jnp.ones((dim,), jnp.float32))
    self.momentum, self.epsilon = momentum, epsilon

  def _scale(self) -> jax.Array:
    return jax.nn.relu(self.gamma[...]) + 1e-6

  def inverse(self, x: jax.Array, *,
              train: bool = False) -> tuple[jax.Array, jax.Array]:
    """`(b, dim)` data to `(b, dim)` latent and the scalar log-det."""
    if train:
      mean = jnp.mean(x, axis=0)
      var = jnp.mean(jnp.square(x - mean[None]), axis=0) + self.epsilon
      m = self.momentum
      self.mean[...] = m * self.mean[...] + (1 - m) * (
        jax.lax.stop_gradient(mean))
      self.var[...] = m * self.var[...] + (1 - m) * jax.lax.stop_gradient(var)
    else:
      mean, var = self.mean[...], self.var[...]
    scale = self._scale()
    z = scale[None] * (x - mean[None]) * jax.lax.rsqrt(var)[None] + (
      self.beta[...][None])
    return z, jnp.sum(jnp.log(scale) - 0.5 * jnp.log(var))

  def forward(self, z: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`(b, dim)` latent to `(b, dim)` data and the scalar log-det."""
    scale, var = self._scale(), self.var[...]
    x = (z - self.beta[...][None]) / scale[None] * jnp.sqrt(var)[None] + (
      self.mean[...][None])
    return x, -jnp.sum(jnp.log(scale) - 0.5 * jnp.log(var))


class AffineCoupling(nnx.Module):
  """RealNVP affine coupling: the first `dim // 2` dims set the affine map
  `x1 * exp(log_scale) + shift` of the others (an MLP of two ReLU layers)."""

  def __init__(self, dim: int, hidden: int, *, rngs: nnx.Rngs):
    self.split = dim // 2
    self.hidden_in = voxel_layers.linear(self.split, hidden, rngs=rngs)
    self.hidden_mid = voxel_layers.linear(hidden, hidden, rngs=rngs)
    self.out = voxel_layers.linear(hidden, 2 * (dim - self.split), rngs=rngs)

  def _shift_log_scale(self, x0: jax.Array) -> tuple[jax.Array, jax.Array]:
    h = jax.nn.relu(self.hidden_mid(jax.nn.relu(self.hidden_in(x0))))
    shift, log_scale = jnp.split(self.out(h), 2, axis=-1)
    return shift, log_scale

  def forward(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`(b, dim)` to `(b, dim)` and the `(b,)` log-det."""
    x0, x1 = x[:, :self.split], x[:, self.split:]
    shift, log_scale = self._shift_log_scale(x0)
    y1 = x1 * jnp.exp(log_scale) + shift
    return jnp.concatenate([x0, y1], axis=-1), jnp.sum(log_scale, axis=-1)

  def inverse(self, y: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Inverse of `forward`, with the `(b,)` log-det of the inverse."""
    y0, y1 = y[:, :self.split], y[:, self.split:]
    shift, log_scale = self._shift_log_scale(y0)
    x1 = (y1 - shift) * jnp.exp(-log_scale)
    return jnp.concatenate([y0, x1], axis=-1), -jnp.sum(log_scale, axis=-1)


class RealNVP(nnx.Module):
  """The box flow (module docstring): a standard normal on latents pushed
  to boxes by `forward`.

  Attributes:
    dim: data and latent dimension.
    norm_blocks: the couplings followed by a BatchNorm bijector.
  """

  def __init__(self, *, dim: int = 24, hidden: int = 512,
               num_blocks: int = 8, norm_every: int = 3, rngs: nnx.Rngs):
    """Builds the flow.

    Args:
      dim: data dimension (24: 8 box corners).
      hidden: width of each coupling's MLP.
      num_blocks: number of couplings.
      norm_every: a BatchNorm bijector after couplings 0, k, 2k, ...; 0
        for none.
      rngs: initialisation keys; not stored.
    """
    if dim < 2 or num_blocks < 1:
      raise ValueError(f"need dim >= 2 and num_blocks >= 1, got dim={dim}, "
                       f"num_blocks={num_blocks}")
    self.dim = int(dim)
    self.couplings = nnx.List([AffineCoupling(dim, hidden, rngs=rngs)
                               for _ in range(num_blocks)])
    self.norm_blocks = tuple(range(0, num_blocks, norm_every)
                             if norm_every else ())
    self.norms = nnx.List([BatchNormBijector(dim) for _ in self.norm_blocks])

  def _check(self, x: jax.Array, name: str) -> None:
    if x.ndim != 2 or x.shape[1] != self.dim:
      raise ValueError(f"{name} must be (b, {self.dim}), got {x.shape}")

  def inverse(self, x: jax.Array, *,
              train: bool = False) -> tuple[jax.Array, jax.Array]:
    """Data to latent.

    Args:
      x: `(b, dim)` boxes.
      train: BatchNorm bijectors use and update batch statistics.

    Returns:
      `(z, log_det)`: `(b, dim)` latents and `(b,)` `log |det dz/dx|`.
    """
    self._check(x, "x")
    log_det = jnp.zeros(x.shape[:1], x.dtype)
    last = len(self.couplings) - 1
    for i, coupling in enumerate(self.couplings):
      x, ld = coupling.inverse(x)
      log_det = log_det + ld
      if i in self.norm_blocks:
        x, ld = self.norms[self.norm_blocks.index(i)].inverse(x, train=train)
        log_det = log_det + ld
      if i < last:
        x = x[:, ::-1]
    return x, log_det

  def forward(self, z: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Latent to data, the exact inverse of `inverse(train=False)`.

    Args:
      z: `(b, dim)` latents.

    Returns:
      `(x, log_det)`: `(b, dim)` boxes and `(b,)` `log |det dx/dz|`.
    """
    self._check(z, "z")
    log_det = jnp.zeros(z.shape[:1], z.dtype)
    last = len(self.couplings) - 1
    for i in reversed(range(len(self.couplings))):
      if i < last:
        z = z[:, ::-1]
      if i in self.norm_blocks:
        z, ld = self.norms[self.norm_blocks.index(i)].forward(z)
        log_det = log_det + ld
      z, ld = self.couplings[i].forward(z)
      log_det = log_det + ld
    return z, log_det
