"""Per-frame health checks of a run: say what happened, and when something looks wrong.

The runner (``framework.pipeline``) calls ``RunDiagnostics.check`` after each stage of a
frame and ``RunDiagnostics.end_frame`` once the frame is done. The checks look at what
the stage produced, not at the ground truth, so they work on any recording:

    kind              when                                             per-frame check
    silhouette_empty  a view's mask covers < ``min_silhouette`` of the image (all black)
    silhouette_full   a view's mask covers > ``full_silhouette`` of the image
    bounds_units      the voxel grid spans more than ``max_extent_m`` metres (millimetres?)
    hull_empty        no voxel although the silhouettes show someone
    hull_tiny         fewer voxels than ``min_hull_m3`` of volume (a person is ~0.1 m^3)
    hull_absurd       more than ``max_hull_fraction`` of the grid occupied: the frame's
                      blobs, segmentation and projection are skipped (the guard)
    hull_at_bounds    more than ``bounds_touch`` of the hull's voxels on one side or the
                      top face of the grid: the capture volume cuts the people
    no_blobs          the blob stage found no blob in any view
    blobs_unfused     2D blobs were found but none was fused into a 3D blob

A check that is the consequence of an earlier one in the same frame is not made (no
``hull_empty`` or ``no_blobs`` when the silhouettes are empty, no ``blobs_unfused`` when
a hull check fired). Each
kind prints ONE line (``warning: ...``, on stderr) at the first frame it happens, naming
the likely causes and the fix; every frame it happens on is counted. ``warnings()`` and
``counts()`` are what ``run.json`` stores (see ``framework.pipeline``):

    warnings  {kind: {"message": the printed line without "warning: ", "count": frames,
               "first_frame": frame number, "views": {camera: frames} (view checks only)}}
    counts    what a user can check on a take without ground truth, ``null`` where a
              stage is off or no frame gave a value:
              frames_skipped    frames whose downstream stages the guard skipped
              silhouette_pct    {camera: {"mean", "min", "max"}}: mask area, % of image
              voxels            {"mean", "min", "max"} occupied voxels per frame
              blobs_per_frame   {"head", "hands", "feet", "other", "views_2d"}: mean
                                number of 3D blobs found (observed) per frame by part,
                                and of 2D blobs over all views
              persons_tracked   {"mean", "min", "max", "expected"}: persons whose pose
                                was estimated on the frame (a held pose does not count);
                                without a pose stage, persons with labelled voxels

Thresholds are the config's ``diagnostics`` block (``DiagnosticsConfig``). Plain
plumbing: the checks count, they change no stage's output (the runner applies the
guard).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from framework.data import BlobDetections, Segmentation, VoxelVolume
from framework.errors import ConfigError

PART_GROUPS: dict[str, str] = {"face": "head", "right_hand": "hands", "left_hand": "hands",
                               "right_foot": "feet", "left_foot": "feet"}
"""Blob part -> the group the summary counts it in (anything else: "other")."""
GROUPS: tuple[str, ...] = ("head", "hands", "feet", "other")


@dataclass(frozen=True)
class DiagnosticsConfig:
    """Thresholds of the health checks (config block ``diagnostics``).

    Attributes:
        max_hull_fraction: a hull occupying more of the voxel grid is absurd (all-white
            masks fill the whole grid); the frame skips blobs, segmentation and
            projection, and the pose stage sees an empty frame. In (0, 1]; 1 = no guard.
        min_hull_m3: a non-empty hull smaller than this volume (m^3) is tiny; a person's
            hull is ~0.1 m^3 or more, so 0.01 is ~350 voxels of 3 cm.
        min_silhouette: a view whose mask covers less of the image (fraction) is empty.
        full_silhouette: a view whose mask covers more of the image (fraction) is
            near-full.
        bounds_touch: share of the hull's voxels in the outer layer of one side or the
            top face of the grid above which the capture volume cuts the people (the
            floor face is not checked: feet stand on it).
        max_extent_m: a voxel grid longer than this (metres) on an axis has bounds or a
            calibration in the wrong units.
    """

    max_hull_fraction: float = 0.5
    min_hull_m3: float = 0.01
    min_silhouette: float = 0.001
    full_silhouette: float = 0.6
    bounds_touch: float = 0.02
    max_extent_m: float = 50.0

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> DiagnosticsConfig:
        """Build from the config's ``diagnostics`` block; one ``ConfigError`` line
        naming a bad or unknown key."""
        cfg = dict(cfg or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ConfigError(f"unknown key diagnostics.{unknown[0]}; diagnostics accepts: "
                              f"{', '.join(sorted(known))}")
        values: dict[str, float] = {}
        for key, value in cfg.items():
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"diagnostics.{key} must be a number, got {value!r}")
            values[key] = float(value)
        out = cls(**values)
        for key in ("max_hull_fraction", "min_silhouette", "full_silhouette", "bounds_touch"):
            v = getattr(out, key)
            if not 0.0 < v <= 1.0 and not (key == "min_silhouette" and v == 0.0):
                raise ConfigError(f"diagnostics.{key} must be a fraction in (0, 1], got {v}")
        for key in ("min_hull_m3", "max_extent_m"):
            if not getattr(out, key) >= 0.0:
                raise ConfigError(f"diagnostics.{key} must be >= 0, got {getattr(out, key)}")
        return out


class _Stat:
    """Running mean / min / max of a per-frame value (memory stays flat on long takes)."""

    def __init__(self) -> None:
        self.n, self.total, self.lo, self.hi = 0, 0.0, math.inf, -math.inf

    def add(self, value: float) -> None:
        if math.isfinite(value):
            self.n += 1
            self.total += value
            self.lo, self.hi = min(self.lo, value), max(self.hi, value)

    @property
    def mean(self) -> float:
        return self.total / self.n if self.n else math.nan

    def as_dict(self, digits: int = 3) -> dict[str, float] | None:
        if not self.n:
            return None
        return {"mean": round(self.mean, digits), "min": round(self.lo, digits),
                "max": round(self.hi, digits)}


def _stderr_line(line: str) -> None:
    """Print a line on stderr without breaking a tqdm progress bar."""
    try:
        from tqdm import tqdm

        tqdm.write(line, file=sys.stderr)
    except ImportError:  # pragma: no cover
        print(line, file=sys.stderr)


class RunDiagnostics:
    """Health checks and counts of one run (see the module docstring).

    Args:
        config: thresholds.
        cameras: camera names, in view order.
        num_persons: persons the take holds (P).
        plugins: {stage: plugin name} of the enabled stages (for the fix in messages).
        dataset: the dataset plugin's name (``folder`` names the take's folders).
        emit: called with each warning line (default: print on stderr).
    """

    def __init__(self, config: DiagnosticsConfig, cameras: Sequence[str], num_persons: int,
                 plugins: Mapping[str, str] | None = None, dataset: str = "",
                 emit: Callable[[str], None] | None = None) -> None:
        self.config = config
        self.cameras = list(cameras)
        self.num_persons = int(num_persons)
        self.plugins = dict(plugins or {})
        self.dataset = dataset
        self.emit = emit or _stderr_line
        self._warnings: dict[str, dict[str, Any]] = {}
        self._sil = [_Stat() for _ in self.cameras]
        self._voxels = _Stat()
        self._blobs = {g: _Stat() for g in GROUPS}
        self._blobs2d = _Stat()
        self._persons = _Stat()
        self.frames_skipped = 0
        self.start_frame()

    # ------------------------------------------------------------------ per frame
    def start_frame(self) -> None:
        """Forget the previous frame's values (call before the first stage)."""
        self._frame: dict[str, float] = {}
        self._seen_people = True  # the silhouettes show someone (True when unknown)
        self._sil_pct = math.nan  # mean silhouette area over the views, %
        self._hull_ok = True  # no hull check fired on this frame

    def check(self, field: str, result: Any) -> bool:
        """Check the output of the stage that fills ``field`` (``STAGE_TABLE``) of
        ``result`` (a ``FrameResult``); True when the guard asks to skip the frame's
        downstream stages (an absurd hull)."""
        frame = int(result.frame.index)
        if field == "silhouettes" and result.silhouettes is not None:
            self._check_silhouettes(frame, result)
        elif field == "volume" and result.volume is not None:
            return self._check_volume(frame, result.volume)
        elif field == "blobs" and result.blobs is not None:
            self._check_blobs(frame, result.blobs)
        return False

    def end_frame(self, result: Any, skipped: bool) -> dict[str, float]:
        """Count the finished frame; returns its ``diag.*`` columns for frames.csv:
        ``diag.skipped`` (1 when the guard skipped the downstream stages), and where the
        stage ran ``diag.silhouette_pct`` (mean over views), ``diag.voxels``,
        ``diag.blobs`` (3D blobs found), ``diag.persons`` (persons tracked)."""
        if skipped:
            self.frames_skipped += 1
        persons = self._persons_tracked(result)
        if persons is not None:
            self._persons.add(float(persons))
            self._frame["diag.persons"] = float(persons)
        return {"diag.skipped": float(skipped), **self._frame}

    def _check_silhouettes(self, frame: int, result: Any) -> None:
        sil = np.asarray(result.silhouettes)
        if sil.ndim != 3 or sil.shape[0] != len(self.cameras):
            return  # the reconstruction stage reports the mismatch
        n = sil.shape[0]
        # per view: count_nonzero of a whole array is a fast popcount, with axis= it is not
        area = np.array([np.count_nonzero(v) for v in sil], dtype=np.float64) / \
            max(sil[0].size, 1)
        valid = np.ones(n, dtype=bool)
        if result.frame.valid_views is not None:
            valid = np.asarray(result.frame.valid_views, dtype=bool).reshape(n)
        for v in np.flatnonzero(valid):
            self._sil[v].add(100.0 * float(area[v]))
        if valid.any():
            self._frame["diag.silhouette_pct"] = float(100.0 * area[valid].mean())
        empty = valid & (area < self.config.min_silhouette)
        full = valid & (area > self.config.full_silhouette)
        self._seen_people = int(np.count_nonzero(valid & ~empty)) >= 2
        self._sil_pct = float(100.0 * area[valid].mean()) if valid.any() else 0.0
        if empty.any():
            cams = [self.cameras[v] for v in np.flatnonzero(empty)]
            self._warn("silhouette_empty", frame, lambda: self._empty_message(frame, cams),
                       cams)
        if full.any():
            views = np.flatnonzero(full)
            cams = [self.cameras[v] for v in views]
            pct = 100.0 * float(area[views].max())
            self._warn("silhouette_full", frame,
                       lambda: self._full_message(frame, cams, pct), cams)

    def hull_absurd(self, vol: VoxelVolume) -> bool:
        """Whether the guard skips the downstream stages for this hull (over
        ``max_hull_fraction`` of the grid); pure, so another thread may ask it."""
        m = len(vol)
        return m > 0 and m / float(np.prod(np.asarray(vol.shape, dtype=np.int64))) \
            > self.config.max_hull_fraction

    def _check_volume(self, frame: int, vol: VoxelVolume) -> bool:
        c = self.config
        m = len(vol)
        self._voxels.add(float(m))
        self._frame["diag.voxels"] = float(m)
        shape = np.asarray(vol.shape, dtype=np.int64)
        extent = shape * float(vol.voxel_size)
        if extent.max() > c.max_extent_m:
            size = " x ".join(f"{e:.0f}" for e in extent)
            self._warn("bounds_units", frame, lambda: (
                f"the voxel grid is {size} m at frame {frame}: bounds (or the calibration) "
                "in millimetres? give dataset.bounds (or reconstruction.bounds) in metres, "
                "e.g. [[-1.5,-1.5,0],[1.5,1.5,2.2]]"))
        if m == 0:
            self._hull_ok = False  # no blob can be fused into an empty hull
            if self._seen_people:
                seen = (f" although the silhouettes cover {self._sil_pct:.1f}% of the images"
                        if math.isfinite(self._sil_pct) else "")
                self._warn("hull_empty", frame, lambda: (
                    f"hull empty at frame {frame}{seen}: the capture volume misses the "
                    "people or the cameras disagree; check dataset.bounds (metres, world Z "
                    "up; `mvmocap show-rig TAKE` outlines the volume in every view) and the "
                    "calibration (units in metres, camera names matching the image "
                    "folders)"))
            return False
        fraction = m / float(np.prod(shape))
        if self.hull_absurd(vol):
            self._warn("hull_absurd", frame, lambda: (
                f"hull fills {100 * fraction:.0f}% of the voxel grid at frame {frame} ({m} "
                f"voxels, over diagnostics.max_hull_fraction={c.max_hull_fraction:g}): "
                "near-full silhouettes (all-white or inverted masks, a wrong background "
                "plate) or cameras that do not see the volume; blobs, segmentation and "
                "projection are skipped on such frames (frames.csv diag.skipped=1)"))
            return True
        tiny = c.min_hull_m3 / float(vol.voxel_size) ** 3
        if m < tiny:
            self._warn("hull_tiny", frame, lambda: (
                f"hull of only {m} voxels ({1000 * m * float(vol.voxel_size) ** 3:.1f} "
                f"litres) at frame {frame}, a person fills about "
                f"{0.1 / float(vol.voxel_size) ** 3:.0f} at this resolution: fragmentary "
                "silhouettes (check them with `mvmocap render`; silhouette=background "
                "thresholds or plates) or cameras that disagree (calibration, "
                "synchronisation; reconstruction.min_views lets a view miss)"))
        touch, face = _face_share(vol.indices, shape)
        if touch > c.bounds_touch:
            self._warn("hull_at_bounds", frame, lambda: (
                f"{100 * touch:.0f}% of the hull's voxels lie on the {face} face of the "
                f"voxel grid at frame {frame}: the capture volume cuts the people; widen "
                "dataset.bounds (or reconstruction.bounds; `mvmocap show-rig TAKE` shows "
                "the volume)"))
        return False

    def _check_blobs(self, frame: int, blobs: BlobDetections) -> None:
        counts = dict.fromkeys(GROUPS, 0)
        for b in blobs.blobs3d:
            if b.observed:
                counts[PART_GROUPS.get(b.part, "other")] += 1
        n2d = sum(len(v) for v in blobs.blobs2d)
        for g in GROUPS:
            self._blobs[g].add(float(counts[g]))
        self._blobs2d.add(float(n2d))
        found = sum(counts.values())
        self._frame["diag.blobs"] = float(found)
        if found:
            return
        if n2d == 0:
            # colours, not the hull: only empty silhouettes explain it
            if self._seen_people:
                self._warn("no_blobs", frame, lambda: self._no_blob_message(frame))
        elif self._hull_ok:  # fusion keeps blobs near the hull: a hull problem explains it
            self._warn("blobs_unfused", frame, lambda: (
                f"{n2d} colour blobs found in the views at frame {frame} but none fused in "
                "3D: the views disagree; check the calibration and the cameras' "
                "synchronisation, or loosen blobs.fusion.max_ray_dist / "
                "blobs.fusion.min_views"))

    def _persons_tracked(self, result: Any) -> int | None:
        if "pose" in self.plugins:
            if not result.poses:
                return 0
            return sum(1 for p in result.poses
                       if math.isfinite(float(p.score)) and np.all(np.isfinite(p.params)))
        seg: Segmentation | None = result.segmentation
        if "segmentation" in self.plugins:
            if seg is None:
                return 0
            labels = np.asarray(seg.labels)
            return int(np.count_nonzero(np.unique(labels[labels > 0])))
        return None

    # ------------------------------------------------------------------ messages
    def _mask_source(self, cams: list[str]) -> str:
        if self.plugins.get("silhouette") == "given":
            folder = f"masks/{cams[0]}/ folder" if len(cams) == 1 else \
                "masks/<camera>/ folders"
            where = (f"the take's {folder} (0 = background, any other value = person)"
                     if self.dataset == "folder" else "the dataset's masks")
            return f"check {where}"
        return ("check the background plate (background/<camera>.png) or the model "
                "(silhouette.method, silhouette.chroma_threshold / brightness_threshold)")

    def _empty_message(self, frame: int, cams: list[str]) -> str:
        which = _cameras(cams)
        if self.plugins.get("silhouette") == "given":
            return (f"masks all black in {which} at frame {frame}: no one seen there; "
                    f"{self._mask_source(cams)}, or use silhouette=background")
        return (f"silhouettes empty in {which} at frame {frame}: the background model "
                f"sees no one (a person standing still fades into a learned model); "
                f"{self._mask_source(cams)}")

    def _full_message(self, frame: int, cams: list[str], pct: float) -> str:
        which = _cameras(cams)
        limit = 100 * self.config.full_silhouette
        if self.plugins.get("silhouette") == "given":
            return (f"masks nearly all white in {which} at frame {frame} (up to {pct:.0f}% "
                    f"of the image, over {limit:.0f}%): inverted or blank masks; "
                    f"{self._mask_source(cams)}, or use silhouette=background")
        return (f"silhouettes cover up to {pct:.0f}% of the image in {which} at frame "
                f"{frame} (over {limit:.0f}%): a wrong plate, a lighting change or a moving "
                f"camera; {self._mask_source(cams)}")

    def _no_blob_message(self, frame: int) -> str:
        name = self.plugins.get("blobs", "")
        if name == "skin_color":
            fix = ("the take's skin and shoe colours lie outside blobs.skin_lower / "
                   "skin_upper and blobs.shoe_lower / shoe_upper (OpenCV HSV); tune them, "
                   "or use blobs=example_based")
        elif name == "example_based":
            fix = ("the colour model (blobs.model) does not match this take's skin and "
                   "shoes; learn one from the take or tune the model")
        else:
            fix = f"the blobs plugin {name!r} does not match this take's colours"
        return (f"no colour blob found in any view at frame {frame}: {fix}; also check "
                "blobs.min_area / max_area for the image size")

    # ------------------------------------------------------------------ bookkeeping
    def _warn(self, kind: str, frame: int, message: Callable[[], str],
              cams: Sequence[str] = ()) -> None:
        if kind.startswith(("hull_", "bounds_")):
            self._hull_ok = False  # the blob checks would report its consequences
        rec = self._warnings.get(kind)
        if rec is None:
            rec = {"message": message(), "count": 0, "first_frame": frame}
            if cams:
                rec["views"] = {}
            self._warnings[kind] = rec
            self.emit(f"warning: {rec['message']}")
        rec["count"] += 1
        for cam in cams:
            rec["views"][cam] = rec["views"].get(cam, 0) + 1

    def warnings(self) -> dict[str, dict[str, Any]]:
        """{kind: {"message", "count", "first_frame"[, "views"]}} (module docstring)."""
        return {k: {**v, **({"views": dict(v["views"])} if "views" in v else {})}
                for k, v in self._warnings.items()}

    def counts(self) -> dict[str, Any]:
        """The run's counts for ``run.json`` (module docstring); None where n/a."""
        sil = {cam: s.as_dict(2) for cam, s in zip(self.cameras, self._sil, strict=True)}
        blobs = None
        if self._blobs2d.n:
            blobs = {g: round(self._blobs[g].mean, 3) for g in GROUPS}
            blobs["views_2d"] = round(self._blobs2d.mean, 3)
        persons = self._persons.as_dict()
        if persons is not None:
            persons["expected"] = self.num_persons
        return {"frames_skipped": self.frames_skipped,
                "silhouette_pct": sil if any(v is not None for v in sil.values()) else None,
                "voxels": self._voxels.as_dict(1),
                "blobs_per_frame": blobs,
                "persons_tracked": persons}


def _cameras(cams: Sequence[str]) -> str:
    if len(cams) == 1:
        return f"camera {cams[0]}"
    shown = ", ".join(cams[:4]) + (f" and {len(cams) - 4} more" if len(cams) > 4 else "")
    return f"cameras {shown}"


FACES: tuple[tuple[str, int, bool], ...] = (
    ("x-min", 0, False), ("x-max", 0, True), ("y-min", 1, False), ("y-max", 1, True),
    ("z-max (top)", 2, True))
"""The grid faces the bounds check looks at (name, axis, at the max end); not the floor."""


def _face_share(indices: np.ndarray, shape: np.ndarray) -> tuple[float, str]:
    """(largest share of the voxels ``indices`` [M,3] in the outer layer of one face of
    ``FACES``, that face's name); M >= 1."""
    idx = np.asarray(indices)
    best, name = 0.0, FACES[0][0]
    for face, axis, top in FACES:
        layer = int(shape[axis]) - 1 if top else 0
        share = np.count_nonzero(idx[:, axis] == layer) / len(idx)
        if share > best:
            best, name = float(share), face
    return best, name


def blank_result(result: Any, num_persons: int) -> Any:
    """A copy of ``result`` (a ``FrameResult``) in which nobody is seen: no silhouette
    pixel, an empty volume on the same grid, no blob, an empty segmentation and empty
    per-person masks. The runner gives it to the pose stage on a frame the guard skips,
    so that the stage's sequence (poses.json, BVH) keeps one entry per frame: a person
    without voxels holds the previous pose, as when they leave the volume."""
    from framework.stages import FrameResult

    vol = result.volume
    sil = result.silhouettes
    n = len(sil) if sil is not None else result.frame.num_views
    shape = (np.asarray(sil).shape[1:] if sil is not None
             else result.frame.images.shape[1:3])
    persons = tuple(range(1, int(num_persons) + 1))
    empty = np.zeros((n, *shape), dtype=bool)
    return FrameResult(
        frame=result.frame,
        silhouettes=empty if sil is not None else None,
        volume=VoxelVolume(vol.origin, vol.voxel_size, vol.shape, np.zeros((0, 3), np.int32)),
        blobs=BlobDetections([[] for _ in range(n)], []),
        segmentation=Segmentation(np.zeros(0, dtype=np.int16), persons),
        masks={p: empty.copy() for p in persons},
    )


def summary_lines(info: Mapping[str, Any]) -> list[str]:
    """Lines of the end-of-run summary from a ``run.json`` dict (``counts``,
    ``warnings``): what the run saw, for a user to check; no line for what does not
    apply (a stage that is off), so no NaN."""
    counts = info.get("counts") or {}
    out: list[str] = [f"  {'':40s} {'mean':>7s} {'min':>7s} {'max':>7s}"]
    sil = counts.get("silhouette_pct")
    if sil:
        out.append("  silhouette area, % of image")
        for cam, s in sil.items():
            if s is not None:
                out.append(f"    {cam:38s} {s['mean']:7.1f} {s['min']:7.1f} {s['max']:7.1f}")
    vox = counts.get("voxels")
    if vox:
        out.append(f"  {'voxels per frame':40s} {vox['mean']:7.0f} {vox['min']:7.0f} "
                   f"{vox['max']:7.0f}")
    blobs = counts.get("blobs_per_frame")
    if blobs:
        parts = "  ".join(f"{g} {blobs[g]:.1f}" for g in GROUPS if g != "other" or blobs[g])
        out.append(f"  {'blobs found per frame (3D, mean)':40s} {parts}  "
                   f"(2D in all views {blobs['views_2d']:.1f})")
    persons = counts.get("persons_tracked")
    if persons:
        out.append(f"  {'persons tracked per frame':40s} {persons['mean']:7.2f} "
                   f"{persons['min']:7.0f} {persons['max']:7.0f}   of {persons['expected']}")
    skipped = counts.get("frames_skipped")
    if skipped:
        out.append(f"  {'frames skipped (absurd hull)':40s} {skipped:7d}")
    warnings = info.get("warnings") or {}
    if warnings:
        kinds = f"{len(warnings)} kind" + ("s" if len(warnings) > 1 else "")
        out.append(f"warnings ({kinds}, details in run.json):")
        for kind, w in warnings.items():
            out.append(f"  {kind}: {w['count']} frame(s) from frame {w['first_frame']}: "
                       f"{w['message']}")
    else:
        out.append("warnings: none")
    return out
