"""Metrics of the blobs stage against the true blob centres (``GroundTruth.blobs``).

Per frame, over the *observed* output 3D blobs (a blob kept at its last position with
``observed=False`` is a guess, not a measurement):

- ``blobs.error_mm``: median distance between each output blob and the true centre of
  its labelled (person, part); a merged blob counts once per person it carries.
- ``blobs.identity_accuracy``: share of the non-merged output blobs whose person is the
  true one, the true one being the person owning the nearest true blob of the same
  colour kind (skin: face and hands; shoe: feet). Merged blobs (``len(persons) > 1``)
  are excluded: which person "owns" a handshake blob has no single answer.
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
    errors, ident, parts = [], [], []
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
            ident.append(float(owner == persons[0]))
    return {
        "blobs.error_mm": float(np.median(errors) * 1e3) if errors else math.nan,
        "blobs.identity_accuracy": float(np.mean(ident)) if ident else math.nan,
        "blobs.part_accuracy": float(np.mean(parts)) if parts else math.nan,
        "blobs.recall": len(covered) / float(P * len(PARTS)),
        "blobs.merged": float(sum(b.merged for b in blobs)),
    }
