"""``MultiViewFuser.fuse_many`` (one compiled call for several fusion problems) against
the loop over ``fuse_sources``, and ``KeypointBlobs.fuse_persons`` on it against the
one-group-after-another reference, on studio keypoints with their detector errors
(noise, dropout, swaps, false positives) through the handshake (contact frames)."""

from __future__ import annotations

import numpy as np
import pytest

from framework.stages import FrameResult
from plugins.blobs.triangulation import MultiViewFuser, Observations2D
from tests.test_keypoints import _stages, studio

FRAMES = 12  # the hands touch in frames 5..7 (SMALL studio)


@pytest.fixture(scope="module")
def recorded():
    """Per frame: (hull, the fusion problems ``fuse_persons`` posed, its output), and
    the stage (numba kernels) and whether each frame's hands touch."""
    reg, ds = studio("synthetic_handshake", frames=FRAMES)
    recon, blobs = _stages(reg, ds, {"fusion": {"max_reproj_px": 6.0}})
    frames, touching = [], []
    seen: list[Observations2D] = []
    calls = {"fuse_many": 0, "sequential": 0}
    orig = MultiViewFuser.fuse_many
    sequential = blobs._regroup_sequential

    def spy(self, problems, hull=None):
        seen.extend(problems)
        calls["fuse_many"] += bool(problems)
        return orig(self, problems, hull)

    def spy_sequential(*a, **k):
        calls["sequential"] += 1
        return sequential(*a, **k)

    MultiViewFuser.fuse_many = spy
    blobs._regroup_sequential = spy_sequential
    try:
        for i in range(FRAMES):
            fr = ds[i]
            res = FrameResult(frame=fr, silhouettes=fr.silhouettes)
            res.volume = recon(res)
            hull = blobs.fuser.hull(res.volume, res.volume.dense())
            b2 = blobs.detect(fr.keypoints, fr.valid_views)
            seen.clear()
            calls.update(fuse_many=0, sequential=0)
            got = blobs.fuse_persons(b2, hull)
            frames.append((hull, list(seen), b2, got, dict(calls)))
            touching.append(fr.gt.touching)
    finally:
        MultiViewFuser.fuse_many = orig
        del blobs._regroup_sequential
    return blobs, frames, touching, ds


def _same(a, b) -> None:
    """Two ``fuse_sources`` results are the same: positions to the bit, views, errors,
    colours, sources."""
    (ba, sa), (bb, sb) = a, b
    assert len(ba) == len(bb) == len(sa) == len(sb)
    for x, y in zip(ba, bb, strict=True):
        assert np.array_equal(x.position, y.position)
        assert x.views == y.views and x.kind == y.kind and x.part == y.part
        assert x.error_px == y.error_px and x.persons == y.persons == set()
        assert np.array_equal(x.color, y.color) and x.observed and y.observed
    for x, y in zip(sa, sb, strict=True):
        assert x.dtype == y.dtype and np.array_equal(x, y)


def _numpy_fuser(blobs, ds) -> MultiViewFuser:
    ref = MultiViewFuser(blobs.fuser.config, "numpy")
    ref.prepare(ds.rig)
    return ref


def test_fuse_many_equals_the_fuse_sources_loop(recorded):
    blobs, frames, touching, ds = recorded
    assert any(touching) and not all(touching)
    ref = _numpy_fuser(blobs, ds)
    found = 0
    rng = np.random.default_rng(7)
    for hull, problems, _, _, _ in frames:
        assert problems
        # an empty problem and one of a single point among the real ones
        one = problems[0]
        probs = [Observations2D.empty("hand")] + problems + [
            Observations2D("foot", one.center[:1], one.view[:1], one.area[:1],
                           one.color[:1])]
        for h in (hull, None):
            got = blobs.fuser.fuse_many(probs, h)
            want = [ref.fuse_sources(p, h) for p in probs]
            assert len(got) == len(probs)
            for a, b in zip(got, want, strict=True):
                _same(a, b)
            assert got[0] == ([], []) and got[-1] == ([], [])
            found += sum(len(g[0]) for g in got)
        # colour blobs: weights and colours that differ, points not normalised yet
        coloured = [Observations2D(p.kind, p.center, p.view, rng.uniform(1, 400, len(p)),
                                   rng.uniform(0, 255, (len(p), 3))) for p in problems]
        got = blobs.fuser.fuse_many(coloured, hull)
        for a, b in zip(got, [ref.fuse_sources(p, hull) for p in coloured], strict=True):
            _same(a, b)
            assert all(np.any(x.color > 0) for x in a[0])
    assert found > 20 * FRAMES
    assert blobs.fuser.fuse_many([], None) == []
    assert ref.fuse_many(frames[0][1], frames[0][0])[0][0]  # the numpy path: the loop


def test_fuse_many_rejects_views_beyond_the_rig(recorded):
    blobs = recorded[0]
    bad = Observations2D("hand", np.zeros((3, 2)), np.array([0, 1, 99]), np.ones(3),
                         np.zeros((3, 3)))
    with pytest.raises(ValueError, match="views must be in"):
        blobs.fuser.fuse_many([Observations2D.empty("face"), bad], None)


def _sequential(stage):
    """The stage with every per-group re-fusion one group after another (the loop
    ``fuse_persons`` ran before its batched call)."""
    def regroup(arrays, members, obs, hull):
        return {k: stage._regroup_sequential(k, inn, ~np.logical_or.reduce(inn), obs, hull)
                for k, inn in members.items()}

    stage._regroup = regroup
    return stage


def test_fuse_persons_unchanged_against_the_numpy_reference(recorded):
    blobs, frames, touching, ds = recorded
    reg, _ = studio("synthetic_handshake", frames=FRAMES)
    _, ref = _stages(reg, ds, {"fusion": {"max_reproj_px": 6.0}, "kernels": "numpy"})
    ref = _sequential(ref)
    calls = {"regroup": 0, "sequential": 0}
    regroup, sequential = blobs._regroup, blobs._regroup_sequential

    def count_regroup(arrays, members, obs, hull):
        calls["regroup"] += bool(members)
        return regroup(arrays, members, obs, hull)

    def count_sequential(*a):
        calls["sequential"] += 1
        return sequential(*a)

    blobs._regroup, blobs._regroup_sequential = count_regroup, count_sequential
    try:
        for hull, _, b2, before, n in frames:
            # two compiled calls (faces + hands + feet, the re-fusions), one more for
            # the pool when a group took an unclaimed point, more only when a later
            # group saw it (then one by one)
            assert n["fuse_many"] <= 3 or n["sequential"]
            got = blobs.fuse_persons(b2, hull)
            want = ref.fuse_persons(b2, hull)
            for out in (got, before):
                assert out[1] == want[1] and out[2] == want[2]
                assert len(out[0]) == len(want[0])
                for x, y in zip(out[0], want[0], strict=True):
                    assert np.array_equal(x.position, y.position)
                    assert (x.kind, x.views, x.error_px) == (y.kind, y.views, y.error_px)
    finally:
        blobs._regroup, blobs._regroup_sequential = regroup, sequential
    # the contact frames took the re-fusions, and some the one-by-one path
    assert calls["regroup"] >= 2 and calls["sequential"] >= 1
    assert any(n["fuse_many"] == 2 for *_, n in frames)
    assert sum(n["fuse_many"] <= 2 for *_, n in frames) >= FRAMES - 3


def test_fuse_many_takes_fuse_sources_where_the_row_keys_overflow(recorded):
    """A view with hundreds of points (8 views x log2(B + 1) >= 62 bits): that problem
    goes through ``fuse_sources``, the others through the compiled call."""
    blobs, frames, _, ds = recorded
    hull, problems = frames[0][0], frames[0][1]
    hand = next(p for p in problems if p.kind == "hand" and len(p))
    rng = np.random.default_rng(3)
    many = 230
    centre = np.concatenate([rng.uniform(0, 320, (many, 2)), hand.center])
    view = np.concatenate([np.zeros(many, np.int64), hand.view])
    order = np.argsort(view, kind="stable")
    big = Observations2D("hand", centre[order], view[order], np.ones(len(view)),
                         np.zeros((len(view), 3)))
    assert np.bincount(big.view).max() >= many
    ref = _numpy_fuser(blobs, ds)
    got = blobs.fuser.fuse_many([hand, big], hull)
    _same(got[0], ref.fuse_sources(hand, hull))
    _same(got[1], ref.fuse_sources(big, hull))
    assert got[1][0]
