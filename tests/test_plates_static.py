"""Plates from the take with a person who never moves (the other views cannot show the
background behind him either): the static-object removal, and the plate anomaly it
starts from. Six cameras in a ring, a textured backdrop; person 1 walks across, person 2
holds one pose for the whole take."""

from __future__ import annotations

import numpy as np
import pytest

from plugins.dataset import motions
from plugins.dataset.synthetic import SyntheticStudio
from plugins.pose.kinematics import Skeleton
from plugins.silhouette.plates import estimate_plates, person_columns, plate_anomaly

F = 10


@pytest.fixture(scope="module")
def still_take():
    sks = [Skeleton(height=1.75), Skeleton(height=1.65)]
    a = motions.walk_by(sks[0], F, y=-0.4, x0=-1.2, x1=1.2)
    b = np.repeat(motions.walk_by(sks[1], 2, y=0.5, x0=0.3, x1=0.3)[:1], F, axis=0)
    ds = SyntheticStudio("still", sks, np.stack([a, b], axis=1), 10.0, seed=0,
                         num_cameras=6, width=240, height=180, focal=200.0,
                         radius=4.5, camera_height=1.6)
    frames = [ds[i] for i in range(F)]
    return ds, frames


def _behind(ds, frames, ests):
    """Per view: the share of person 2's pixels (frame 0) where the plate is far from the
    clean background (> 25 grey levels in some channel)."""
    clean = ds.background()
    out = []
    for v, est in enumerate(ests):
        still = frames[0].gt.label_maps[v] == 2
        err = np.abs(est.plate.astype(int) - clean[v].astype(int)).max(axis=-1)
        out.append(float(np.mean(err[still] > 25)) if still.sum() > 100 else 0.0)
    return np.array(out)


def test_a_person_who_never_moves_is_removed_from_the_plates(still_take):
    ds, frames = still_take
    info = ds.info()
    kw = dict(cams=list(ds.rig), bounds=info.bounds, hull_passes=1)
    kept, _ = estimate_plates(lambda i: frames[i], F, len(ds.rig), F, static_objects=False,
                              floor=False, **kw)
    assert np.median(_behind(ds, frames, kept)) > 0.5  # the take alone keeps him
    ests, _ = estimate_plates(lambda i: frames[i], F, len(ds.rig), F, **kw)
    behind = _behind(ds, frames, ests)
    assert np.median(behind) < 0.15 and behind.max() < 0.35, behind
    clean = ds.background()
    for v, est in enumerate(ests):  # nothing else changed much
        people = (frames[0].gt.label_maps[v] > 0)
        err = np.abs(est.plate.astype(int) - clean[v].astype(int)).max(axis=-1)
        assert np.mean(err[~people] > 25) < 0.02, v
        assert est.guessed is not None and est.guessed.shape == est.plate.shape[:2]


def test_plate_anomaly_marks_rare_colours_inside_the_volume_only():
    rng = np.random.default_rng(0)
    plate = np.clip(rng.normal([150, 120, 110], 6, (60, 80, 3)), 0, 255).astype(np.uint8)
    inside = np.zeros((60, 80), bool)
    inside[10:50, 20:60] = True
    plate[20:30, 30:40] = (40, 60, 150)  # a blue shirt inside the volume's image
    plate[0:8, 0:8] = (40, 60, 150)  # ... and the same blue beyond it: common there?
    a = plate_anomaly(plate, inside, rare=1e-3)
    assert not a[~inside].any()
    assert not a[20:30, 30:40].any()  # 64 pixels of that blue outside: not rare
    plate[0:8, 0:8] = plate[50:58, 70:78]
    a = plate_anomaly(plate, inside, rare=1e-3)
    assert a[20:30, 30:40].all() and a.sum() == 100
    assert not plate_anomaly(plate, np.ones_like(inside)).any()  # no background to learn


def test_person_columns_extend_leg_only_components_upward():
    voxel = 0.05
    shape = [40, 40, 44]  # 2.0 x 2.0 x 2.2 m
    zs = (np.arange(shape[2]) + 0.5) * voxel
    grid = np.zeros(shape, bool)
    grid[8:10, 8:10, :18] = True  # legs to 0.9 m: two shins standing on the floor
    grid[8:10, 12:14, :18] = True
    grid[8:11, 9:13, 16:18] = True  # ... joined at the hips
    grid[28:32, 28:32, :36] = True  # a whole person (to 1.8 m)
    grid[28:31, 5:8, 10:20] = True  # something floating (0.5-1.0 m)
    out = person_columns(grid.reshape(-1), shape, zs, voxel, 1.2, 1.9, 0.15).reshape(shape)
    assert out[grid].all()  # nothing is taken away
    column = (out & ~grid)[:, :, 30]  # added at 1.5 m: only above the legs
    assert column[9, 11] and column[5:14, 5:17].sum() == column.sum()
    assert column.sum() >= (10 - 8 + 6) * (14 - 8 + 6) - 20  # the footprint widened
    assert np.array_equal(out[:, :, zs > 1.9], grid[:, :, zs > 1.9])  # up to 1.9 m
    assert np.array_equal(out[20:, 20:], grid[20:, 20:])  # the whole person unchanged
    assert np.array_equal(out[25:, :10], grid[25:, :10])  # the floating part unchanged
    none = np.zeros(shape, bool).reshape(-1)
    assert not person_columns(none, shape, zs, voxel, 1.2, 1.9, 0.15).any()

