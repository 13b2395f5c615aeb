"""Evaluation metrics of Humt et al. (IROS 2023): regions, surfaces, grasps.

Volumetric metrics count query points, uniform in the cube, of one view:
`labels` `(..., m)` with 0 free, 1 occupied, 2 uncertain, and predicted
boolean masks of the same shape; leading axes (views) are kept, the last
(points) is counted over. Results are fractions in [0, 1] (the paper prints
percent) and NaN where a ratio is 0/0 (e.g. the uncertain IoU of a view with
neither ground-truth nor predicted uncertain points), so averages over views
use `nanmean`.

An empty prediction is a failure, never dropped from a mean: where the view
has true positives, IoU, recall and F1 are 0 (their counts say so) and
precision, 0/0 by its counts, is counted as 0 (torchmetrics' zero-division
value, which the official `eval_occupancy` uses); GMR, the occupied
prediction's miss share, is then 1. Only a view with neither true nor
predicted points of a region leaves that region's scores undefined.

  * Occupied region: positives `label == 1`; ground-truth uncertain points
    are negatives, as in the official `eval_occupancy`.
  * Uncertain region: positives `label == 2`.
  * Grasp risks (the paper's Sec. "Metrics"), from occupied-vs-free and
    uncertain-vs-free counts: within ground-truth free points,
    `FP_x = pred_x` and `TN_x = not pred_x`; within ground truth `x`,
    `TP_x = pred_x` and `FN_x = pred_free` (neither region predicted).
    A point of one region predicted as the other is neither a hit nor a
    miss: "confusion between occupied and uncertain regions does not affect
    these metrics".

      GCR = (FN_occ + FN_unc) / (TP_occ + FN_occ + TP_unc + FN_unc)
      GMR = FP_occ / (FP_occ + TP_occ)
      GER = |FP_occ u FP_unc| / (FP_occ + TN_occ)

    GER is then the fraction of free space that either predicted region
    blocks, each point counted once. "Uncertainty ignored" evaluates them
    with an empty uncertain prediction.

Chamfer-L1 is in units of the ground-truth object's largest bounding-box
extent (the paper prints it x100), for the occupied mesh and for the
uncertain region's mesh alike. It is NaN where the ground-truth surface is
empty (a view without a true uncertain region) and `EMPTY_CHAMFER` (1.0,
one object size) where the prediction is empty but the truth is not.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
import scipy.spatial

FREE, OCCUPIED, UNCERTAIN = 0, 1, 2
# Chamfer-L1 of an empty prediction against a non-empty truth, in object
# sizes: a fixed failure value that any prediction near the object beats
# (two surfaces inside the object's box are on average well under one
# size apart), so a missing region never scores better than a wrong one.
EMPTY_CHAMFER = 1.0


class Confusion(NamedTuple):
  """Counts of a binary classification, `(...)` integer arrays."""

  tp: np.ndarray
  fp: np.ndarray
  fn: np.ndarray
  tn: np.ndarray


def _ratio(num, den):
  """`num / den`, NaN where `den == 0`."""
  num = np.asarray(num, np.float64)
  den = np.asarray(den, np.float64)
  with np.errstate(divide="ignore", invalid="ignore"):
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def _check_masks(labels, **masks) -> np.ndarray:
  labels = np.asarray(labels)
  if not np.isin(labels, (FREE, OCCUPIED, UNCERTAIN)).all():
    raise ValueError("labels: values must be 0 (free), 1 (occupied) or "
                     "2 (uncertain)")
  for name, mask in masks.items():
    if np.shape(mask) != labels.shape:
      raise ValueError(f"{name}: shape {np.shape(mask)} differs from "
                       f"labels {labels.shape}")
  return labels


def confusion(pred, target) -> Confusion:
  """Confusion counts over the last axis.

  Args:
    pred: `(..., m)` boolean predicted positives.
    target: `(..., m)` boolean true positives.

  Returns:
    `Confusion` of `(...)` counts.
  """
  pred = np.asarray(pred, bool)
  target = np.asarray(target, bool)
  if pred.shape != target.shape:
    raise ValueError(f"pred: shape {pred.shape} differs from target "
                     f"{target.shape}")
  return Confusion(tp=np.sum(pred & target, -1),
                   fp=np.sum(pred & ~target, -1),
                   fn=np.sum(~pred & target, -1),
                   tn=np.sum(~pred & ~target, -1))


def scores(counts: Confusion) -> dict[str, np.ndarray]:
  """IoU, precision, recall and F1 of confusion counts.

  Args:
    counts: `(...)` counts.

  Returns:
    `{"iou", "precision", "recall", "f1"}` of `(...)` fractions, NaN on 0/0.
    F1 is `2 TP / (2 TP + FP + FN)`, equal to `2PR / (P + R)` where defined
    and 0 when there are positives but no true positives. Precision of an
    empty prediction (`TP + FP == 0`) is 0 where there are positives
    (`TP + FN > 0`), so the failure enters means (module docstring).
  """
  tp, fp, fn = counts.tp, counts.fp, counts.fn
  missed = (np.asarray(tp + fp) == 0) & (np.asarray(tp + fn) > 0)
  return {"iou": _ratio(tp, tp + fp + fn),
          "precision": np.where(missed, 0.0, _ratio(tp, tp + fp)),
          "recall": _ratio(tp, tp + fn),
          "f1": _ratio(2 * tp, 2 * tp + fp + fn)}


def region_metrics(labels, pred_occupied, pred_uncertain
                   ) -> dict[str, np.ndarray]:
  """Segmentation scores of the occupied and the uncertain region.

  Args:
    labels: `(..., m)` ground truth, 0 free, 1 occupied, 2 uncertain.
    pred_occupied: `(..., m)` boolean predicted occupied region.
    pred_uncertain: `(..., m)` boolean predicted uncertain region.

  Returns:
    `{"occupied/iou", ..., "uncertain/f1"}` of `(...)` fractions.
  """
  labels = _check_masks(labels, pred_occupied=pred_occupied,
                        pred_uncertain=pred_uncertain)
  out = {}
  for name, pred, cls in (("occupied", pred_occupied, OCCUPIED),
                          ("uncertain", pred_uncertain, UNCERTAIN)):
    for key, value in scores(confusion(pred, labels == cls)).items():
      out[f"{name}/{key}"] = value
  return out


def grasp_risks(labels, pred_occupied, pred_uncertain
                ) -> dict[str, np.ndarray]:
  """Grasp collision, miss and exclusion risks (module docstring).

  Args:
    labels: `(..., m)` ground truth, 0 free, 1 occupied, 2 uncertain.
    pred_occupied: `(..., m)` boolean predicted occupied region.
    pred_uncertain: `(..., m)` boolean predicted uncertain region; may
      overlap `pred_occupied` (GER counts such points once).

  Returns:
    `{"gcr", "gmr", "ger"}` of `(...)` fractions, NaN on 0/0, except that
    GMR of an empty occupied prediction is 1 where the view has occupied
    points (precision 0, module docstring).

  References:
    Humt et al., "Shape Completion with Prediction of Uncertain Regions",
    IROS 2023, Sec. "Metrics".
  """
  labels = _check_masks(labels, pred_occupied=pred_occupied,
                        pred_uncertain=pred_uncertain)
  occ = np.asarray(pred_occupied, bool)
  unc = np.asarray(pred_uncertain, bool)
  free = ~occ & ~unc
  gt_free, gt_occ, gt_unc = (labels == FREE, labels == OCCUPIED,
                             labels == UNCERTAIN)

  def count(mask):
    return np.sum(mask, -1)

  tp_occ, fn_occ = count(gt_occ & occ), count(gt_occ & free)
  tp_unc, fn_unc = count(gt_unc & unc), count(gt_unc & free)
  fp_occ, tn_occ = count(gt_free & occ), count(gt_free & ~occ)
  blocked = count(gt_free & (occ | unc))
  return {"gcr": _ratio(fn_occ + fn_unc, tp_occ + fn_occ + tp_unc + fn_unc),
          "gmr": np.where((fp_occ + tp_occ == 0) & (count(gt_occ) > 0),
                          1.0, _ratio(fp_occ, fp_occ + tp_occ)),
          "ger": _ratio(blocked, fp_occ + tn_occ)}


def view_metrics(labels, pred_occupied, pred_uncertain
                 ) -> dict[str, np.ndarray]:
  """All point-counting metrics of one view (or a leading batch of views).

  Args:
    labels: `(..., m)` ground truth, 0 free, 1 occupied, 2 uncertain.
    pred_occupied: `(..., m)` boolean predicted occupied region.
    pred_uncertain: `(..., m)` boolean predicted uncertain region.

  Returns:
    `region_metrics` plus `"ignored/{gcr,gmr,ger}"` (uncertain prediction
    taken as empty) and `"considered/{gcr,gmr,ger}"`.
  """
  out = region_metrics(labels, pred_occupied, pred_uncertain)
  ignored = grasp_risks(labels, pred_occupied,
                        np.zeros(np.shape(pred_uncertain), bool))
  considered = grasp_risks(labels, pred_occupied, pred_uncertain)
  out.update({f"ignored/{k}": v for k, v in ignored.items()})
  out.update({f"considered/{k}": v for k, v in considered.items()})
  return out


def handle_coverage(labels, handle, pred_occupied, pred_uncertain
                    ) -> dict[str, np.ndarray]:
  """How much of the true handle the prediction covers, and at what cost.

  What a grasp planner that avoids mesh and uncertain region needs: the
  handle's share inside either. Query points are uniform (within the
  inner cube that holds objects and regions), so point counts stand for
  volumes.

  Args:
    labels: `(..., m)` ground truth, 0 free, 1 occupied, 2 uncertain.
    handle: `(..., m)` bool, the query lies in the true handle part of the
      solid.
    pred_occupied: `(..., m)` predicted occupied region.
    pred_uncertain: `(..., m)` predicted uncertain region.

  Returns:
    `"handle/recall"` (fraction of handle points in occupied or
    uncertain), its parts `"handle/recall_mesh"` (in occupied) and
    `"handle/recall_uncertain"` (in uncertain only), `"handle/volume_ratio"`
    (predicted uncertain points / handle points),
    `"handle/true_volume_ratio"` (true uncertain points / handle points:
    the volume ratio of a prediction of exactly the true region, the
    floor of `volume_ratio` for a region that covers the handle by
    covering the true region) and `"handle/body_ratio"` (predicted
    uncertain points / occupied points of the true solid, defined for
    handle-less objects too); NaN where the view has no handle point.
  """
  handle = np.asarray(handle, bool)
  occupied = np.asarray(pred_occupied, bool)
  uncertain = np.asarray(pred_uncertain, bool) & ~occupied
  labels = _check_masks(labels, handle=handle, pred_occupied=occupied,
                        pred_uncertain=uncertain)
  size = handle.sum(-1)
  in_mesh = (handle & occupied).sum(-1)
  in_region = (handle & uncertain).sum(-1)
  solid = labels == OCCUPIED
  truth = labels == UNCERTAIN
  return {"handle/recall": _ratio(in_mesh + in_region, size),
          "handle/recall_mesh": _ratio(in_mesh, size),
          "handle/recall_uncertain": _ratio(in_region, size),
          "handle/volume_ratio": _ratio(uncertain.sum(-1), size),
          "handle/true_volume_ratio": _ratio(truth.sum(-1), size),
          "handle/body_ratio": _ratio(uncertain.sum(-1), solid.sum(-1))}


def sample_surface(vertices, faces, num_points: int,
                   rng: np.random.Generator) -> np.ndarray:
  """Points uniform on a triangle mesh's surface (area-weighted).

  Args:
    vertices: `(v, 3)` coordinates.
    faces: `(f, 3)` vertex indices, `f >= 1` with positive total area.
    num_points: samples `n`.
    rng: numpy generator.

  Returns:
    `(n, 3)` float64 points.
  """
  vertices = np.asarray(vertices, np.float64)
  tri = vertices[np.asarray(faces, np.int64)]
  area = 0.5 * np.linalg.norm(
    np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=-1)
  if not area.sum() > 0:
    raise ValueError("faces: the mesh has no area to sample")
  face = rng.choice(len(tri), size=num_points, p=area / area.sum())
  u, v = rng.random((2, num_points))
  # Reflecting (u, v) across u + v = 1 keeps samples inside the triangle
  # and uniform.
  flip = u + v > 1.0
  u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
  t = tri[face]
  return (t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0])
          + v[:, None] * (t[:, 2] - t[:, 0]))


def normalization(gt_vertices) -> tuple[np.ndarray, float]:
  """Centre and scale of the ground truth's bounding box.

  Args:
    gt_vertices: `(v, 3)` ground-truth mesh vertices (or surface points).

  Returns:
    `(centre (3,), extent)`: the box centre and its largest side.
  """
  gt_vertices = np.asarray(gt_vertices, np.float64)
  lo, hi = gt_vertices.min(0), gt_vertices.max(0)
  extent = float(np.max(hi - lo))
  if not extent > 0:
    raise ValueError("gt_vertices: the ground truth has zero extent")
  return (lo + hi) / 2.0, extent


def chamfer_l1_points(pred_points, gt_points, centre, extent: float
                      ) -> float:
  """Chamfer-L1 of two point samples after normalising both.

  Args:
    pred_points: `(n, 3)` samples of the predicted surface.
    gt_points: `(k, 3)` samples of the ground-truth surface.
    centre: `(3,)` subtracted from both.
    extent: both are divided by it.

  Returns:
    `(accuracy + completeness) / 2`, the mean Euclidean nearest-neighbour
    distances pred->gt and gt->pred, in units of `extent`.
  """
  pred = (np.asarray(pred_points, np.float64) - centre) / extent
  gt = (np.asarray(gt_points, np.float64) - centre) / extent
  accuracy = scipy.spatial.cKDTree(gt).query(pred)[0].mean()
  completeness = scipy.spatial.cKDTree(pred).query(gt)[0].mean()
  return float(0.5 * (accuracy + completeness))


def chamfer_l1(pred_mesh, gt_mesh, num_samples: int = 100_000,
               seed: int = 0, reference=None) -> float:
  """Chamfer-L1 between a predicted and a ground-truth surface.

  Both surfaces are sampled with `num_samples` points (the same seed, so
  identical meshes give exactly 0) and normalised by the ground truth's
  bounding box (centre, largest extent), as the official `eval_mesh`; a
  region's surfaces (the uncertain region) are normalised by the whole
  object's box instead, passed as `reference`.

  Args:
    pred_mesh: object with `vertices (v, 3)` and `faces (f, 3)` (e.g. a
      `trimesh.Trimesh`), any frame shared with `gt_mesh`.
    gt_mesh: the ground-truth mesh, same frame.
    num_samples: points per surface.
    seed: seed of the sampling.
    reference: `(v, 3)` vertices whose bounding box normalises; default
      `gt_mesh.vertices`.

  Returns:
    CD-L1 in units of the reference's largest extent (x100 in the paper's
    tables); NaN if the ground truth has no faces, else `EMPTY_CHAMFER` if
    the prediction has none.
  """
  if len(gt_mesh.faces) == 0:
    return math.nan
  if len(pred_mesh.faces) == 0:
    return EMPTY_CHAMFER
  centre, extent = normalization(gt_mesh.vertices if reference is None
                                 else reference)
  pred = sample_surface(pred_mesh.vertices, pred_mesh.faces, num_samples,
                        np.random.default_rng(seed))
  gt = sample_surface(gt_mesh.vertices, gt_mesh.faces, num_samples,
                      np.random.default_rng(seed))
  return chamfer_l1_points(pred, gt, centre, extent)


def metric_entries(rows: Sequence[Mapping]) -> list[dict]:
  """The metric entries ("region/name" keys) of each per-view row."""
  return [{k: v for k, v in row.items() if "/" in k} for row in rows]


def mean_metrics(rows: Sequence[Mapping[str, float]]) -> dict[str, float]:
  """Mean of each metric over views, ignoring NaN (undefined) entries.

  Args:
    rows: per-view metric dicts.

  Returns:
    `{key: nanmean}`; NaN where a metric is undefined in every view.
  """
  keys = list(dict.fromkeys(k for row in rows for k in row))
  out = {}
  for key in keys:
    values = np.array([row.get(key, np.nan) for row in rows], np.float64)
    finite = values[~np.isnan(values)]
    out[key] = float(finite.mean()) if finite.size else math.nan
  return out
