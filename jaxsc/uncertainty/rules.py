"""The four rules that turn model outputs into occupied and uncertain regions.

One rule per method of Humt et al. (IROS 2023), as the official code applies
them at query points (`eval.py`) and on grids (`vis_inference.py`). Every rule
is a pure function of arrays of any shape, so it serves `(m,)` query points,
`(b, m)` batches and `(b, r, r, r)` grids alike; statistics that the rules
compare against ("below/above average") are means over `axis`, which must
span the points of *one* shape (e.g. `axis=-1` for `(b, m)`, `axis=(1, 2, 3)`
for `(b, r, r, r)`; `None` for one unbatched shape). `reference` replaces that
mean, for evaluations that see only part of the points (multiresolution).

Precedence: occupied wins. A point is uncertain only where it is not
occupied, so the two regions are disjoint and `labels` is well defined.

Thresholds: `tau` is the occupancy threshold, `tau_u` the uncertainty one,
both probabilities in (0, 1).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxsc.uncertainty import measures


class Regions(NamedTuple):
  """Predicted regions: two disjoint boolean masks of the same shape."""

  occupied: object
  uncertain: object


def check_probability(value: float, name: str) -> None:
  """Raises ValueError naming `name` unless `0 < value < 1`."""
  if not 0.0 < float(value) < 1.0:
    raise ValueError(f"{name} must be a probability in (0, 1), got {value}")


def check_thresholds(tau: float, tau_u: float, *, ordered: bool,
                     max_tau_u: float | None = None,
                     names: tuple[str, str] = ("tau", "tau_u")) -> None:
  """The one check of a pair of thresholds, for every rule and caller.

  Args:
    tau: occupancy threshold.
    tau_u: uncertainty threshold.
    ordered: the rule needs `tau_u < tau` (gradient, variance).
    max_tau_u: `tau_u` must lie below it (variance rule: 0.5).
    names: how the caller calls the two (e.g. the CLI's flag names).

  Raises:
    ValueError: naming the threshold and the problem.
  """
  check_probability(tau, names[0])
  check_probability(tau_u, names[1])
  if ordered and not tau_u < tau:
    raise ValueError(f"{names[1]} ({tau_u}) must be below {names[0]} "
                     f"({tau})")
  if max_tau_u is not None and not tau_u < max_tau_u:
    raise ValueError(f"{names[1]} must be below {max_tau_u} for this rule, "
                     f"got {tau_u}")


def _mean(values, axis, reference, xnp):
  """The per-shape average a rule compares with, broadcastable to values."""
  if reference is not None:
    return reference
  return xnp.mean(values, axis=axis, keepdims=True)


def gradient_rule(logits, grad_norm, *, tau: float, tau_u: float,
                  axis=None, reference=None, xnp=np) -> Regions:
  """Binary model: uncertain where occupancy is low and the field is flat.

  Occupied where `logit >= logit(tau)`. Uncertain where
  `logit(tau_u) <= logit < logit(tau)` and `grad_norm <= mean(grad_norm)`:
  the network is unsure (low but non-zero occupancy) and the occupancy does
  not change sharply, unlike the thin shell around a confident surface.

  The paper takes the gradient of the probability, the official code that of
  the logit; the rule accepts either, as computed by
  `transforms.value_and_grad_norm(..., of=...)`.

  Args:
    logits: `(...)` occupancy logits.
    grad_norm: `(...)` norms of the occupancy gradient wrt the point.
    tau: occupancy threshold.
    tau_u: uncertainty threshold, `tau_u < tau`.
    axis: axes over which `mean(grad_norm)` runs (one shape's points).
    reference: a precomputed mean gradient norm, broadcastable to `logits`;
      overrides `axis`.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    `Regions` of `(...)` boolean masks.

  References:
    Humt et al., "Shape Completion with Prediction of Uncertain Regions",
    IROS 2023, Sec. "Uncertain Shape Completion" (gradient criterion).
  """
  check_thresholds(tau, tau_u, ordered=True)
  occupied = logits >= float(measures.logit(tau))
  low = logits >= float(measures.logit(tau_u))
  flat = grad_norm <= _mean(grad_norm, axis, reference, xnp)
  return Regions(occupied, low & flat & ~occupied)


def trinary_rule(logits, *, tau: float, tau_u: float, xnp=np) -> Regions:
  """Trinary model: per-class thresholds on the softmax, not its argmax.

  Occupied where `p(occupied) >= tau`; uncertain where
  `p(uncertain) >= tau_u` and not occupied (both can pass when
  `tau + tau_u <= 1`; the official code leaves that case open).

  Args:
    logits: `(..., 3)` logits of (free, occupied, uncertain).
    tau: threshold on `p(occupied)`.
    tau_u: threshold on `p(uncertain)`.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    `Regions` of `(...)` boolean masks.

  References:
    Humt et al., IROS 2023, Sec. "Network, Training & Hyperparameters"
    (thresholds instead of argmax).
  """
  check_thresholds(tau, tau_u, ordered=False)
  if logits.shape[-1:] != (3,):
    raise ValueError(f"logits: expected (..., 3) trinary logits, got shape "
                     f"{logits.shape}")
  probs = measures.softmax(logits, xnp=xnp)
  occupied = probs[..., 1] >= tau
  return Regions(occupied, (probs[..., 2] >= tau_u) & ~occupied)


def variance_rule(mean_probs, variance, *, tau: float, tau_u: float,
                  axis=None, reference=None, xnp=np) -> Regions:
  """MC dropout and VAE: uncertain where the passes disagree at low occupancy.

  With `p` the mean probability over the passes and `l = logit(p)`: occupied
  where `p >= tau`; uncertain where
  `logit(tau_u) <= l <= 0.5 * logit(tau_u)` and `variance >= mean(variance)`,
  and not occupied. The upper bound is the official code's (e.g. tau_u = 0.1
  admits p in [0.1, 0.25]); the paper states only the variance criterion.

  Args:
    mean_probs: `(...)` mean occupied probability over the passes.
    variance: `(...)` variance of the probability over the passes.
    tau: occupancy threshold.
    tau_u: uncertainty threshold, `tau_u < min(tau, 0.5)` so that the
      logit interval is not empty.
    axis: axes over which `mean(variance)` runs (one shape's points).
    reference: a precomputed mean variance, broadcastable to `mean_probs`;
      overrides `axis`.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    `Regions` of `(...)` boolean masks.

  References:
    Humt et al., IROS 2023, Sec. "Network, Training & Hyperparameters"
    (variance above average).
  """
  check_thresholds(tau, tau_u, ordered=True, max_tau_u=0.5)
  # logit is monotonic, so the logit bounds are compared as probabilities,
  # which needs no clipping of p at 0 or 1.
  upper = 1.0 / (1.0 + np.exp(-0.5 * float(measures.logit(tau_u))))
  occupied = mean_probs >= tau
  band = (mean_probs >= tau_u) & (mean_probs <= upper)
  spread = variance >= _mean(variance, axis, reference, xnp)
  return Regions(occupied, band & spread & ~occupied)


def labels(regions: Regions, xnp=np):
  """Per-point labels of predicted regions.

  Args:
    regions: disjoint `(...)` masks.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    `(...)` uint8: 0 free, 1 occupied, 2 uncertain.
  """
  out = xnp.where(regions.occupied, 1, xnp.where(regions.uncertain, 2, 0))
  return out.astype(xnp.uint8)


def masked_field(values, mask, level: float, margin: float = 0.1, xnp=np):
  """A scalar field whose superlevel set `{field >= level}` is `mask`.

  Meshes a rule's region by marching cubes at `level`: keeps `values` inside
  the region (they must be `>= level` there, as every rule guarantees for
  its logit) and sets `level - margin` outside. This is the official code's
  construction for the binary, dropout and VAE uncertain meshes, with
  `level = logit(tau_u)`.

  For multiresolution evaluation of such a field, give the rule a fixed
  `reference` (e.g. the mean gradient norm or variance over a dense grid at
  the base resolution): refined points cluster near surfaces, so their own
  mean is not the uniform average the rule is defined with.

  Args:
    values: `(...)` logits the region was thresholded from.
    mask: `(...)` boolean region.
    level: iso-level of the mesh.
    margin: how far below `level` the outside is set; small, so the mesh
      stays near the masked points.
    xnp: `numpy` or `jax.numpy`.

  Returns:
    `(...)` float field, `values` inside, `level - margin` outside.
  """
  if not margin > 0:
    raise ValueError(f"margin must be positive, got {margin}")
  return xnp.where(mask, values, level - margin)
