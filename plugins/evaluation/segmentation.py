"""Segmentation metrics against the dataset's ground truth, per frame.

Keys (NaN where not applicable):
    segmentation.voxel_accuracy: share of body voxels (ground truth label > 0; voxels
        inside no body, e.g. visual-hull ghosts, are left out) labelled with the true person.
    segmentation.voxel_accuracy_touching: the same, NaN unless ``gt.touching`` is True.
    segmentation.voxel_accuracy_best_perm: the same under the best permutation of person
        ids. Person ids are fixed by the blob identities, so the headline accuracy uses
        the identity; a gap between the two means the identities were swapped.
    segmentation.voxel_iou: per-person IoU of the body-voxel sets, mean over persons.
    segmentation.mask_iou: per-person 2D IoU of ``result.masks[p]`` against
        ``gt.label_maps == p``, mean over views and persons (pairs with an empty union
        are skipped).
    segmentation.mask_iou_min_view: the lowest per-view mean of those IoUs over the
        views of the frame, so a view where people occlude each other shows.
    segmentation.energy: the Segmentation's energy (NaN for methods minimising none).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from framework.registry import hookimpl
from framework.stages import FrameResult

NAN = math.nan


def _confusion(pred: np.ndarray, truth: np.ndarray, persons: list[int]) -> np.ndarray:
    """C[i, j] = number of voxels predicted persons[i] whose truth is persons[j]."""
    index = {p: i for i, p in enumerate(persons)}
    n = len(persons)
    pi = np.array([index.get(int(p), n) for p in range(int(max(persons)) + 1)])
    c = np.zeros((n + 1, n), dtype=np.int64)
    np.add.at(c, (pi[np.clip(pred, 0, len(pi) - 1)], pi[truth]), 1)
    return c[:n]


def voxel_metrics(
    labels: np.ndarray, truth: np.ndarray, persons: list[int]
) -> tuple[float, float, float]:
    """(accuracy, accuracy under the best id permutation, mean per-person IoU) over the
    body voxels (truth > 0). labels, truth: [M] person ids."""
    body = truth > 0
    if not body.any():
        return NAN, NAN, NAN
    pred, tru = labels[body].astype(np.int64), truth[body].astype(np.int64)
    acc = float(np.mean(pred == tru))
    c = _confusion(pred, tru, persons)
    n = len(persons)
    if n <= 7:
        best = max(c[list(perm), range(n)].sum() for perm in itertools.permutations(range(n)))
        best_acc = float(best) / len(tru)
    else:  # too many permutations: not reported
        best_acc = NAN
    ious = []
    for p in persons:
        a, b = pred == p, tru == p
        union = np.count_nonzero(a | b)
        if union:
            ious.append(np.count_nonzero(a & b) / union)
    return acc, best_acc, float(np.mean(ious)) if ious else NAN


def mask_ious(masks: dict[int, np.ndarray], label_maps: np.ndarray) -> np.ndarray:
    """[N,P] IoU of masks[p] [N,H,W] and label_maps == p per view and person (NaN where
    the union is empty), persons in ascending id order."""
    persons = sorted(set(masks) | {int(p) for p in np.unique(label_maps) if p > 0})
    out = np.full((label_maps.shape[0], len(persons)), NAN)
    for j, p in enumerate(persons):
        pred = masks.get(p)
        true = label_maps == p
        if pred is None:
            pred = np.zeros_like(true)
        inter = np.count_nonzero(pred & true, axis=(1, 2))
        union = np.count_nonzero(pred | true, axis=(1, 2))
        ok = union > 0
        out[ok, j] = inter[ok] / union[ok]
    return out


def mask_iou(masks: dict[int, np.ndarray], label_maps: np.ndarray) -> float:
    """Mean over views and persons of the IoU of masks[p] [N,H,W] and label_maps == p."""
    ious = mask_ious(masks, label_maps)
    return float(np.nanmean(ious)) if np.isfinite(ious).any() else NAN


def mask_iou_min_view(masks: dict[int, np.ndarray], label_maps: np.ndarray) -> float:
    """The lowest over views of the per-view mean IoU over persons (``mask_ious``)."""
    ious = mask_ious(masks, label_maps)
    seen = np.isfinite(ious).any(axis=1)
    if not seen.any():
        return NAN
    return float(np.min(np.nanmean(ious[seen], axis=1)))


@hookimpl
def mvmocap_evaluate(result: FrameResult) -> dict[str, float] | None:
    seg, volume = result.segmentation, result.volume
    if seg is None or volume is None:
        return None
    out = {
        "segmentation.voxel_accuracy": NAN,
        "segmentation.voxel_accuracy_touching": NAN,
        "segmentation.voxel_accuracy_best_perm": NAN,
        "segmentation.voxel_iou": NAN,
        "segmentation.mask_iou": NAN,
        "segmentation.mask_iou_min_view": NAN,
        "segmentation.energy": float(seg.energy),
    }
    gt = result.frame.gt
    if gt is None:
        return out
    if gt.label_points is not None and len(volume) > 0:
        truth = np.asarray(gt.label_points(volume.centers)).astype(np.int64).ravel()
        persons = sorted(set(seg.persons) | {int(p) for p in np.unique(truth) if p > 0})
        if persons:
            acc, best, iou = voxel_metrics(seg.labels, truth, persons)
            out["segmentation.voxel_accuracy"] = acc
            out["segmentation.voxel_accuracy_best_perm"] = best
            out["segmentation.voxel_iou"] = iou
            if gt.touching is True:
                out["segmentation.voxel_accuracy_touching"] = acc
    if gt.label_maps is not None and result.masks is not None:
        lm = np.asarray(gt.label_maps)
        out["segmentation.mask_iou"] = mask_iou(result.masks, lm)
        out["segmentation.mask_iou_min_view"] = mask_iou_min_view(result.masks, lm)
    return out
