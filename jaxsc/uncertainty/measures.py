"""Reductions of occupancy probabilities and their stochastic samples.

Every function takes `xnp=np` so the same formula runs in numpy on the host
and in `jax.numpy` under jit. Probabilities are of the *occupied* class
unless a docstring says otherwise; samples stack along `axis` (default 0,
the `s` axis of `jax.vmap` over keys). Entropies are in nats.
"""

from __future__ import annotations

import numpy as np

# float32 resolves 1 - 1e-6 from 1, so logit stays finite (|logit| <= 13.8)
# for probabilities that round to exactly 0 or 1.
_EPS = 1e-6


def logit(probs, eps: float = _EPS, xnp=np):
  """Inverse sigmoid, with probabilities clipped to `[eps, 1 - eps]`.

  Args:
    probs: any-shape probabilities in `[0, 1]`.
    eps: clipping margin; keeps the result finite at 0 and 1.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    `log(p) - log(1 - p)`, same shape as `probs`.
  """
  p = xnp.clip(probs, eps, 1.0 - eps)
  return xnp.log(p) - xnp.log1p(-p)


def sigmoid(logits, xnp=np):
  """`1 / (1 + exp(-l))` without overflow at large `|l|`.

  Args:
    logits: any-shape logits.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    Probabilities, same shape.
  """
  return xnp.exp(-xnp.logaddexp(0.0, -logits))


def softmax(logits, axis: int = -1, xnp=np):
  """Class probabilities of `(..., k)` logits (max-shifted).

  Args:
    logits: class logits, classes along `axis`.
    axis: the class axis.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    Probabilities, same shape, summing to 1 along `axis`.
  """
  shifted = xnp.exp(logits - xnp.max(logits, axis=axis, keepdims=True))
  return shifted / xnp.sum(shifted, axis=axis, keepdims=True)


def occupancy_probabilities(logits, num_classes: int, xnp=np):
  """Probabilities of a binary `(...)` or trinary `(..., 3)` head.

  Args:
    logits: binary logits `(...)` or trinary `(..., 3)`.
    num_classes: 1 or 3.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    `sigmoid(logits)` (binary) or the softmax over the last axis.
  """
  if num_classes == 1:
    return sigmoid(logits, xnp=xnp)
  return softmax(logits, axis=-1, xnp=xnp)


def class_vs_rest_logit(logits, cls: int, xnp=np):
  """Binary logit of one class against all others.

  Args:
    logits: `(..., k)` class logits.
    cls: the class index in `[0, k)`.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    `(...)` `l_c - logsumexp(l_others)`; its sigmoid is the softmax
    probability of class `cls`, so marching cubes at `logit(t)` meshes
    `{p_c >= t}`.
  """
  k = logits.shape[-1]
  if not 0 <= cls < k:
    raise ValueError(f"cls must be in [0, {k}), got {cls}")
  others = xnp.stack([logits[..., i] for i in range(k) if i != cls], -1)
  peak = xnp.max(others, axis=-1, keepdims=True)
  rest = xnp.log(xnp.sum(xnp.exp(others - peak), axis=-1)) + peak[..., 0]
  return logits[..., cls] - rest


def sample_mean(samples, axis: int = 0, xnp=np):
  """Mean over the sample axis.

  Args:
    samples: `(s, ...)` probabilities of `s` stochastic passes (samples
      along `axis`).
    axis: the sample axis.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    The mean, `samples` without `axis`.
  """
  return xnp.mean(samples, axis=axis)


def sample_variance(samples, axis: int = 0, ddof: int = 1, xnp=np):
  """Variance over the sample axis, unbiased by default (as the official
  `mc_sample` / `predict_many`, which use `torch.var`).

  Args:
    samples: `(s, ...)` probabilities, `s > ddof` samples along `axis`.
    axis: the sample axis.
    ddof: delta degrees of freedom; 1 gives the unbiased estimate.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    The variance, `samples` without `axis`.

  Raises:
    ValueError: if there are not more samples than `ddof`.
  """
  count = samples.shape[axis]
  if count <= ddof:
    raise ValueError(f"samples: need more than ddof={ddof} samples along "
                     f"axis {axis}, got {count}")
  return xnp.var(samples, axis=axis, ddof=ddof)


def probability_moments(logits, num_classes: int = 1, axis: int = 0,
                        xnp=np):
  """Mean and unbiased variance of the probabilities of stochastic passes.

  The MC-dropout and VAE methods' statistics (`torch.var` in the official
  code is unbiased).

  Args:
    logits: `(s, ...)` logits of `s >= 2` passes along `axis` (trinary:
      classes on the last axis).
    num_classes: 1 or 3.
    axis: the pass axis.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    `(mean, variance)`, each `logits`' shape without `axis`.
  """
  probs = occupancy_probabilities(logits, num_classes, xnp=xnp)
  return (sample_mean(probs, axis=axis, xnp=xnp),
          sample_variance(probs, axis=axis, xnp=xnp))


def binary_entropy(probs, eps: float = _EPS, xnp=np):
  """Entropy of a Bernoulli variable, in nats.

  Args:
    probs: any-shape probabilities of the occupied class.
    eps: clipping margin; `0 log 0` is taken as 0 up to `eps log eps`.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    `-p log p - (1 - p) log(1 - p)`, same shape as `probs`, in `[0, log 2]`.
  """
  p = xnp.clip(probs, eps, 1.0 - eps)
  return -(p * xnp.log(p) + (1.0 - p) * xnp.log1p(-p))


def categorical_entropy(logits, axis: int = -1, xnp=np):
  """Entropy of the softmax distribution of class logits, in nats.

  Args:
    logits: `(..., k)` class logits (classes along `axis`).
    axis: the class axis.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    `(...)` entropy in `[0, log k]`.
  """
  shifted = logits - xnp.max(logits, axis=axis, keepdims=True)
  log_norm = xnp.log(xnp.sum(xnp.exp(shifted), axis=axis, keepdims=True))
  log_probs = shifted - log_norm
  return -xnp.sum(xnp.exp(log_probs) * log_probs, axis=axis)


def mutual_information(samples, axis: int = 0, eps: float = _EPS, xnp=np):
  """Mutual information between the prediction and the stochastic pass.

  The entropy of the mean prediction minus the mean entropy of the passes
  ("BALD"): high where the passes disagree, zero where they all agree.

  Args:
    samples: `(s, ...)` occupied probabilities of `s` passes.
    axis: the sample axis.
    eps: clipping margin of the entropies.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    The mutual information in nats, `samples` without `axis`, `>= 0`.

  References:
    Houlsby et al., "Bayesian Active Learning for Classification and
    Preference Learning", arXiv:1112.5745, Eq. 2.
  """
  total = binary_entropy(xnp.mean(samples, axis=axis), eps, xnp)
  expected = xnp.mean(binary_entropy(samples, eps, xnp), axis=axis)
  # Jensen makes it non-negative; clipping only removes rounding below 0.
  return xnp.maximum(total - expected, 0.0)
