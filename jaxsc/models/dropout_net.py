"""MC-dropout voxel net: the paper's first voxel baseline.

Lundell et al. 2019, as adapted by the official code (`MCDropoutNet`): a
3-D convolutional encoder-decoder over a 40^3 occupancy grid of the input
cloud, with U-Net skip concatenations and a fully connected bottleneck. With
the defaults it has 35,534,289 parameters (BatchNorm statistics excluded).

  e0  Conv 4/2, LeakyReLU, BatchNorm          1 -> 64     40^3 -> 19^3
  e1  Conv 4/2, LeakyReLU, Dropout3d        64 -> 128    19^3 -> 8^3
  e2  Conv 4/2, LeakyReLU, Dropout3d       128 -> 256     8^3 -> 3^3
  fc  Linear, Dropout, ReLU, Linear, Dropout, ReLU   6912 -> 2000 -> 6912
  d2  [fc, e2] ConvT 4/2, ReLU, Dropout3d  512 -> 128     3^3 -> 8^3
  d1  [d2, e1] ConvT 4/2, ReLU, Dropout3d  256 -> 64      8^3 -> 19^3
  d0  [d1, e0] ConvT 4/2                   128 -> 1      19^3 -> 40^3 logits

Dropout3d drops whole channels. Modes of the forward pass:

  * `encode(cloud, key=None)`: deterministic, no dropout.
  * `encode(cloud, key=key)`: an MC-dropout sample. As in the official
    `mc_sample`, only the two bottleneck dropouts are on (`nn.Dropout3d` is
    not an `nn.Dropout`, so the conv dropouts stayed off at test time).
  * `train_forward(cloud, key=key)`: every dropout on, and BatchNorm
    normalises with the batch's statistics and updates its running ones.

BatchNorm in a pure training step. The running statistics are
`nnx.BatchStat` variables that `train_forward` updates in place on the
merged module; a pure step gets them out through `nnx.state`:

  graphdef, params, stats = nnx.split(model, nnx.Param, nnx.BatchStat)

  def loss_fn(params, stats, cloud, targets, key):
    model = nnx.merge(graphdef, params, stats)
    logits = model.train_forward(cloud, key=key)
    return dropout_net_loss(logits, targets), nnx.state(model, nnx.BatchStat)

  grads, stats = jax.grad(loss_fn, has_aux=True)(params, stats, ...)

Evaluation (`encode`, `occupancy_functions`) reads the running statistics
and never changes them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from jaxsc.geometry import voxels
from jaxsc.models import voxel_layers
from jaxsc.types import FeatureField, PointCloud

_KERNEL, _STRIDE = 4, 2
# One key each: e1, e2, fc_in, fc_out, d2, d1 dropouts.
_NUM_DROPOUTS = 6


def encoder_sizes(resolution: int) -> tuple[int, int, int, int]:
  """Grid side after each unpadded 4/2 convolution, e.g. 40, 19, 8, 3."""
  sizes = [int(resolution)]
  for _ in range(3):
    sizes.append((sizes[-1] - _KERNEL) // _STRIDE + 1)
  if sizes[-1] < 1:
    raise ValueError(f"resolution must be >= 22 for three 4/2 "
                     f"convolutions, got {resolution}")
  return tuple(sizes)


def _output_padding(size_in: int, size_out: int) -> int:
  """PyTorch `output_padding` of a 4/2 transposed conv to `size_out`.

  It restores the side that the encoder's floor division lost, e.g. 1 for
  8 -> 19 (18 without).
  """
  extra = size_out - ((size_in - 1) * _STRIDE + _KERNEL)
  if not 0 <= extra < _STRIDE:
    raise ValueError(f"no transposed conv maps side {size_in} to {size_out}")
  return extra


class DropoutNet(nnx.Module):
  """The MC-dropout voxel net (module docstring).

  Attributes:
    num_classes: 1, a binary occupancy model.
    padding: the net cube is `[-(1+padding)/2, (1+padding)/2]^3`.
    resolution: voxels per axis of the input and output grids.
  """

  num_classes = 1

  def __init__(self, *, resolution: int = 40,
               channels: tuple[int, int, int] = (64, 128, 256),
               latent: int = 2000, drop_rate: float = 0.2,
               padding: float = 1.5, rngs: nnx.Rngs):
    """Builds the net.

    Args:
      resolution: voxels per axis, `r`; at least 22.
      channels: encoder channels of e0, e1, e2.
      latent: width of the fully connected bottleneck.
      drop_rate: rate of every dropout, in `[0, 1)`.
      padding: the model's padding (1.5 in the official baseline config).
      rngs: initialisation keys; not stored.
    """
    if len(channels) != 3:
      raise ValueError(f"channels must hold 3 ints, got {channels}")
    if not 0.0 <= drop_rate < 1.0:
      raise ValueError(f"drop_rate must be in [0, 1), got {drop_rate}")
    sizes = encoder_sizes(resolution)
    c0, c1, c2 = channels
    self.resolution = int(resolution)
    self.padding = float(padding)
    conv = lambda i, o: voxel_layers.Conv3d(i, o, _KERNEL, stride=_STRIDE,
                                            rngs=rngs)
    self.e0, self.e1, self.e2 = conv(1, c0), conv(c0, c1), conv(c1, c2)
    # PyTorch's BatchNorm3d: momentum 0.1 on the new batch is 0.9 on the
    # running value in flax's convention.
    self.norm = nnx.BatchNorm(c0, momentum=0.9, epsilon=1e-5, rngs=rngs)
    bottleneck = sizes[3] ** 3 * c2
    self.fc_in = voxel_layers.linear(bottleneck, latent, rngs=rngs)
    self.fc_out = voxel_layers.linear(latent, bottleneck, rngs=rngs)
    deconv = lambda i, o, k: voxel_layers.ConvTranspose3d(
      i, o, _KERNEL, stride=_STRIDE,
      output_padding=_output_padding(sizes[k + 1], sizes[k]), rngs=rngs)
    self.d2 = deconv(2 * c2, c1, 2)
    self.d1 = deconv(2 * c1, c0, 1)
    self.d0 = deconv(2 * c0, 1, 0)
    self.fc_dropout = nnx.Dropout(drop_rate)
    # Dropout3d: one mask value per sample and channel of (b, x, y, z, c).
    self.conv_dropout = nnx.Dropout(drop_rate, broadcast_dims=(1, 2, 3))

  def _drop(self, dropout: nnx.Dropout, x: jax.Array,
            key: jax.Array | None) -> jax.Array:
    """Dropout with `key`, or none at all for `key=None`."""
    if key is None:
      return x
    return dropout(x, deterministic=False, rngs=key)

  def _bottleneck(self, x: jax.Array, keys) -> jax.Array:
    """The fully connected bottleneck, `(b, s, s, s, c)` to the same."""
    h = self._drop(self.fc_dropout, self.fc_in(x.reshape(x.shape[0], -1)),
                   keys[0])
    h = jax.nn.relu(h)
    h = self._drop(self.fc_dropout, self.fc_out(h), keys[1])
    return jax.nn.relu(h).reshape(x.shape)

  def __call__(self, occupancy: jax.Array, *, key: jax.Array | None = None,
               train: bool = False) -> jax.Array:
    """Logits of the completed grid from an input occupancy grid.

    Args:
      occupancy: `(b, r, r, r)` input grid (0 or 1), axis order (x, y, z).
      key: dropout key; None for the deterministic pass.
      train: training mode: all dropouts on (needs `key`) and BatchNorm on
        batch statistics, updating the running ones in place.

    Returns:
      `(b, r, r, r)` occupancy logits.
    """
    r = self.resolution
    if occupancy.ndim != 4 or occupancy.shape[1:] != (r, r, r):
      raise ValueError(f"occupancy must be (b, {r}, {r}, {r}), got "
                       f"{occupancy.shape}")
    if train and key is None:
      raise ValueError("train=True needs a dropout key, got key=None")
    keys = ((None,) * _NUM_DROPOUTS if key is None
            else tuple(jax.random.split(key, _NUM_DROPOUTS)))
    conv_keys = keys[:2] + keys[4:] if train else (None,) * 4
    leaky = jax.nn.leaky_relu  # slope 0.01, PyTorch's default
    s0 = self.norm(leaky(self.e0(occupancy[..., None])),
                   use_running_average=not train)
    s1 = self._drop(self.conv_dropout, leaky(self.e1(s0)), conv_keys[0])
    s2 = self._drop(self.conv_dropout, leaky(self.e2(s1)), conv_keys[1])
    h = self._bottleneck(s2, keys[2:4])
    h = jnp.concatenate([h, s2], axis=-1)
    h = self._drop(self.conv_dropout, jax.nn.relu(self.d2(h)), conv_keys[2])
    h = jnp.concatenate([h, s1], axis=-1)
    h = self._drop(self.conv_dropout, jax.nn.relu(self.d1(h)), conv_keys[3])
    return self.d0(jnp.concatenate([h, s0], axis=-1))[..., 0]

  def voxelize(self, cloud: PointCloud) -> jax.Array:
    """The `(b, r, r, r)` input occupancy grid of a padded cloud."""
    return voxels.voxelize(cloud.points, cloud.mask, self.resolution,
                           self.padding)

  def encode(self, cloud: PointCloud, *,
             key: jax.Array | None = None) -> FeatureField:
    """Runs the whole net on a cloud (model protocol).

    Args:
      cloud: `(b, n, 3)` padded net-frame points and `(b, n)` mask.
      key: MC-dropout key (bottleneck dropouts only); None: deterministic.

    Returns:
      A `FeatureField` whose `voxels` are the `(b, r, r, r)` logits.
    """
    return FeatureField(voxels=self(self.voxelize(cloud), key=key))

  def decode(self, field: FeatureField, points: jax.Array) -> jax.Array:
    """Logits `(b, m)` at `(b, m, 3)` points: the nearest voxel's.

    Points outside the cube get `voxels.OUTSIDE_LOGIT` (certainly free).
    """
    if field.voxels is None:
      raise ValueError("field.voxels is None; DropoutNet.encode fills it")
    return voxels.lookup(field.voxels, points, self.padding)

  def train_forward(self, cloud: PointCloud, *, key: jax.Array) -> jax.Array:
    """Training pass: every dropout on, BatchNorm on batch statistics.

    Args:
      cloud: `(b, n, 3)` padded net-frame points and `(b, n)` mask.
      key: dropout key.

    Returns:
      `(b, r, r, r)` logits, for `losses.dropout_net_loss`. Updates the
      BatchNorm running statistics of this module (module docstring).
    """
    return self(self.voxelize(cloud), key=key, train=True)
