"""Metrics of the blobs stage against the true blob centres (``GroundTruth.blobs``).

Per frame, over the *observed* output 3D blobs (a blob kept at its last position with
``observed=False`` is a guess, not a measurement):

- ``blobs.error_mm``: median distance between each output blob and the true centre of
  its labelled (person, part); a merged blob counts once per person it carries.
- ``blobs.identity_accuracy``: share of the non-merged output blobs whose person is the
  true one. Per colour kind (skin: face and hands; shoe: feet) the output blobs and the
  true blobs are matched one to one by least total distance (Hungarian), and a blob's
  true person owns the true blob it is matched to (an output blob left over owns its
  nearest): two clasped hands 3 cm apart, each blob a centimetre or two off, then count
  by which blob is whose, not by which true hand each happens to lie nearer. Merged
  blobs (``len(persons) > 1``) are excluded: which person "owns" a handshake blob has
  no single answer.
- ``blobs.identity_accuracy_nearest``: the same with each blob's true person the owner
  of its nearest true blob of its kind (two output blobs may claim one true blob).
- ``blobs.part_accuracy``: share of the output blobs whose part is the part of the
  nearest true blob of their kind *of the labelled person* (for a merged blob: correct
  when it holds for every person it carries). A blob within ``TIE_M`` of being as near
  another true blob of its kind as its own (both feet fused into one blob halfway
  between them) has no single nearest part: its part counts as right, instead of being
  decided by the last bits of the arithmetic, which differ between CPUs.
- ``blobs.recall``: share of the true (person, part) blobs that have an observed output
  blob carrying that person and part within 0.1 m.
- ``blobs.merged``: number of merged output blobs.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from framework.data import PARTS
from framework.registry import hookimpl
from framework.stages import FrameResult

KIND_PARTS = {"skin": (0, 1, 2), "shoe": (3, 4)}
RECALL_RADIUS = 0.1
TIE_M = 0.002
"""Metres within which two true blobs count as equally near an output blob."""


@hookimpl
def mvmocap_evaluate(result: FrameResult) -> dict[str, float] | None:
    gt = result.frame.gt
    if result.blobs is None or gt is None or gt.blobs is None:
        return None
    true = np.asarray(gt.blobs, dtype=np.float64)  # [P,5,3]
    P = true.shape[0]
    blobs = [b for b in result.blobs.blobs3d if b.observed and b.part in PARTS]
    errors, ident, nearest, parts = [], [], [], []
    single: dict[str, list[tuple[np.ndarray, int]]] = {}  # kind -> [(position, person)]
    covered: set[tuple[int, int]] = set()
    for b in blobs:
        persons = sorted(p for p in b.persons if 1 <= p <= P)
        if not persons:
            continue
        k = PARTS.index(b.part)
        cand = KIND_PARTS.get(b.kind, tuple(range(len(PARTS))))
        ok_part = True
        for p in persons:
            d = float(np.linalg.norm(b.position - true[p - 1, k]))
            errors.append(d)
            if d <= RECALL_RADIUS:
                covered.add((p, k))
            dk = np.linalg.norm(true[p - 1, list(cand)] - b.position, axis=1)
            ok_part &= bool(dk[cand.index(k)] <= dk.min() + TIE_M) if k in cand else False
        parts.append(float(ok_part))
        if len(persons) == 1:
            d_all = np.linalg.norm(true[:, list(cand)] - b.position, axis=2)  # [P,K]
            owner = int(np.unravel_index(np.argmin(d_all), d_all.shape)[0]) + 1
            nearest.append(float(owner == persons[0]))
            single.setdefault(b.kind, []).append((b.position, persons[0]))
    for kind, items in single.items():
        cand = KIND_PARTS.get(kind, tuple(range(len(PARTS))))
        T = true[:, list(cand)].reshape(-1, 3)  # [P*K,3], person-major
        pos = np.array([x for x, _ in items])
        d = np.linalg.norm(pos[:, None] - T[None], axis=2)  # [n, P*K]
        d = np.where(np.isfinite(d), d, 1e6)  # a true blob not given: never matched
        owner = np.argmin(d, axis=1) // len(cand)
        rows, cols = linear_sum_assignment(d)
        owner[rows] = cols // len(cand)
        ident += [float(owner[j] + 1 == p) for j, (_, p) in enumerate(items)]
    return {
        "blobs.error_mm": float(np.median(errors) * 1e3) if errors else math.nan,
        "blobs.identity_accuracy": float(np.mean(ident)) if ident else math.nan,
        "blobs.identity_accuracy_nearest": float(np.mean(nearest)) if nearest else math.nan,
        "blobs.part_accuracy": float(np.mean(parts)) if parts else math.nan,
        "blobs.recall": len(covered) / float(P * len(PARTS)),
        "blobs.merged": float(sum(b.merged for b in blobs)),
    }
