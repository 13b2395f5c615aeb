"""Training objectives of every model: ConvONet heads and the baselines.

All take logits, never probabilities, and return float32 scalars unless
stated. Reductions follow the official code (method brief, sections 2 and
6): means over points or voxels for ConvONet and the MC-dropout net; sums
over voxels and latent dims, averaged over the batch, for the VAE.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import optax

_LOG_2PI = math.log(2.0 * math.pi)


def _masked_mean(values: jax.Array, mask: jax.Array | None) -> jax.Array:
  """Mean of `values`, over entries where `mask` is True if given."""
  if mask is None:
    return jnp.mean(values)
  if mask.shape != values.shape:
    raise ValueError(f"mask must have shape {values.shape}, got {mask.shape}")
  # where, not a product, so a non-finite value at a masked entry stays out.
  total = jnp.sum(jnp.where(mask, values, 0.0))
  return total / jnp.maximum(jnp.sum(mask.astype(values.dtype)), 1.0)


def binary_loss(logits: jax.Array, targets: jax.Array,
                mask: jax.Array | None = None) -> jax.Array:
  """Mean binary cross-entropy with logits (PyTorch `BCEWithLogits`).

  Args:
    logits: `(...)` occupancy logits, e.g. `(b, m)`.
    targets: `(...)` occupancy in [0, 1], same shape.
    mask: optional `(...)` bool; the mean is over True entries only.

  Returns:
    The mean of `-t log sigmoid(l) - (1 - t) log sigmoid(-l)`.
  """
  if logits.shape != targets.shape:
    raise ValueError(f"targets must have the shape of logits {logits.shape},"
                     f" got {targets.shape}")
  bce = optax.losses.sigmoid_binary_cross_entropy(
    logits, targets.astype(logits.dtype))
  return _masked_mean(bce, mask)


def trinary_loss(logits: jax.Array, labels: jax.Array,
                 mask: jax.Array | None = None) -> jax.Array:
  """Mean 3-way cross-entropy per point (free, occupied, uncertain).

  Args:
    logits: `(..., 3)` logits, class axis last.
    labels: `(...)` int labels in {0, 1, 2}.
    mask: optional `(...)` bool; the mean is over True entries only.

  Returns:
    The mean of `-log softmax(logits)[label]`.
  """
  if logits.ndim < 1 or logits.shape[-1] != 3:
    raise ValueError(f"logits must be (..., 3), got {logits.shape}")
  if labels.shape != logits.shape[:-1]:
    raise ValueError(f"labels must have shape {logits.shape[:-1]}, got "
                     f"{labels.shape}")
  if not jnp.issubdtype(labels.dtype, jnp.integer):
    raise ValueError(f"labels must be integers, got {labels.dtype}")
  labels = labels.astype(jnp.int32)
  if mask is not None:
    if mask.shape != labels.shape:
      raise ValueError(f"mask must have shape {labels.shape}, got "
                       f"{mask.shape}")
    # Padding labels (e.g. -1) index no class; any valid one will do.
    labels = jnp.where(mask, labels, 0)
  ce = optax.losses.softmax_cross_entropy_with_integer_labels(logits, labels)
  return _masked_mean(ce, mask)


def dropout_net_loss(logits: jax.Array, targets: jax.Array) -> jax.Array:
  """The MC-dropout net's loss: BCE with logits, mean over all voxels.

  Args:
    logits: `(b, r, r, r)` voxel logits (`DropoutNet.train_forward`), or
      `(b, m)` those of the voxels holding `m` query points
      (`voxels.lookup`).
    targets: voxel (or query) occupancy in [0, 1], shaped like `logits`
      (`voxels.transfer_nearest` or `voxels.evaluate_at_centres`).

  Returns:
    The mean BCE.
  """
  if logits.ndim not in (2, 4):
    raise ValueError(f"logits must be (b, r, r, r) or (b, m), got "
                     f"{logits.shape}")
  return binary_loss(logits, targets)


def gaussian_kl(mean: jax.Array, logvar: jax.Array) -> jax.Array:
  """`KL(N(mean, exp(logvar)) || N(0, I))`, summed over the last axis.

  Args:
    mean, logvar: `(..., d)` diagonal Gaussian parameters.

  Returns:
    `(...)` the closed form `0.5 * sum(mean^2 + exp(logvar) - 1 - logvar)`.

  References:
    Kingma & Welling, "Auto-Encoding Variational Bayes", arXiv:1312.6114,
    appendix B.
  """
  if mean.shape != logvar.shape:
    raise ValueError(f"logvar must have the shape of mean {mean.shape}, got "
                     f"{logvar.shape}")
  terms = jnp.square(mean) + jnp.exp(logvar) - 1.0 - logvar
  return 0.5 * jnp.sum(terms, axis=-1)


def gaussian_nll(x: jax.Array, mean: jax.Array,
                 logvar: jax.Array) -> jax.Array:
  """`-log N(x; mean, exp(logvar))` of a diagonal Gaussian, summed over d.

  Args:
    x, mean, logvar: `(..., d)`, same shape.

  Returns:
    `(...)` `0.5 * sum((x - mean)^2 / var + logvar + log 2 pi)`.
  """
  if not x.shape == mean.shape == logvar.shape:
    raise ValueError(f"x, mean and logvar must have one shape, got "
                     f"{x.shape}, {mean.shape}, {logvar.shape}")
  terms = jnp.square(x - mean) * jnp.exp(-logvar) + logvar + _LOG_2PI
  return 0.5 * jnp.sum(terms, axis=-1)


def vae_loss(logits: jax.Array, targets: jax.Array, mean: jax.Array,
             logvar: jax.Array, box_latent: jax.Array | None = None,
             voxels_per_target: float = 1.0
             ) -> tuple[jax.Array, dict[str, jax.Array]]:
  """PSSNet's loss: reconstruction + KL + box NLL, averaged over the batch.

  Per sample: the BCE summed over voxels; the KL of the posterior of the
  feature dims (all dims without a box) from N(0, I); and, with a box, the
  NLL of the true box latent under the posterior of the last `k` dims.
  The official code estimates the KL from the one posterior sample
  (`log q(z) - log p(z)`); the closed form used here is that estimate's
  expectation, with the same gradient in expectation and no variance.

  Args:
    logits: `(b, r, r, r)` decoded logits (`TrainOutputs.logits`), or
      `(b, m)` those of the voxels holding `m` query points.
    targets: voxel (or query) occupancy in [0, 1], shaped like `logits`.
    mean, logvar: `(b, latent)` posterior parameters.
    box_latent: optional `(b, k)` latent of the true box (a frozen flow's
      `inverse`); its gradient is stopped.
    voxels_per_target: scales the BCE sum over targets; `r^3 / m` for query
      targets makes it an estimate of the sum over voxels, which keeps the
      balance with the KL.

  Returns:
    `(loss, terms)`: the scalar loss and a dict of the batch-mean
    "reconstruction", "kl" and "box_nll" (0 without a box).
  """
  if logits.ndim not in (2, 4) or targets.shape != logits.shape:
    raise ValueError(f"logits and targets must be one (b, r, r, r) or "
                     f"(b, m) shape, got {logits.shape} and "
                     f"{targets.shape}")
  if mean.ndim != 2 or mean.shape[0] != logits.shape[0]:
    raise ValueError(f"mean must be (b, latent) with b = {logits.shape[0]},"
                     f" got {mean.shape}")
  bce = optax.losses.sigmoid_binary_cross_entropy(
    logits, targets.astype(logits.dtype))
  reconstruction = voxels_per_target * jnp.mean(
    jnp.sum(bce.reshape(bce.shape[0], -1), axis=1))
  if box_latent is None:
    kl = jnp.mean(gaussian_kl(mean, logvar))
    box_nll = jnp.zeros((), jnp.float32)
  else:
    k = box_latent.shape[-1]
    if box_latent.shape != (mean.shape[0], k) or not 0 < k < mean.shape[1]:
      raise ValueError(f"box_latent must be (b, k), 0 < k < "
                       f"{mean.shape[1]}, b = {mean.shape[0]}, got "
                       f"{box_latent.shape}")
    d = mean.shape[1] - k
    kl = jnp.mean(gaussian_kl(mean[:, :d], logvar[:, :d]))
    box_nll = jnp.mean(gaussian_nll(jax.lax.stop_gradient(box_latent),
                                    mean[:, d:], logvar[:, d:]))
  loss = reconstruction + kl + box_nll
  return loss, {"reconstruction": reconstruction, "kl": kl,
                "box_nll": box_nll}


def flow_nll(z: jax.Array, log_det: jax.Array) -> jax.Array:
  """Mean negative log-likelihood of data under a flow, N(0, I) prior.

  Args:
    z: `(b, d)` latents of the data (`RealNVP.inverse(x, train=True)`).
    log_det: `(b,)` `log |det dz/dx|` from the same call.

  Returns:
    `-mean(log N(z; 0, I) + log_det)`, the flow's pretraining loss.

  References:
    Dinh et al., "Density estimation using Real NVP", arXiv:1605.08803,
    eq. 3.
  """
  if z.ndim != 2 or log_det.shape != z.shape[:1]:
    raise ValueError(f"z must be (b, d) and log_det (b,), got {z.shape} "
                     f"and {log_det.shape}")
  log_prior = -0.5 * jnp.sum(jnp.square(z) + _LOG_2PI, axis=-1)
  return -jnp.mean(log_prior + log_det)
