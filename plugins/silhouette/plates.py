"""Background plates estimated from the take itself (helper module, no plugin).

When no clean plate exists, the plate of a camera is estimated from ``K`` frames spread
evenly over the whole take (not the first ones, which may all show a person standing
in the same place):

1. **Statistics image.** Each sample is blurred (``blur_px``: compression noise) and
   shrunk so its long side is at most ``work_size`` pixels; the steps below run at that
   size, only the final median at full resolution. Per-sample gain (flicker, auto
   exposure) is divided out: the median ratio of the sample to the temporal median.
2. **Pass 1: the largest stable cluster** (a mode rather than the temporal median: the
   same when the background shows in most samples). Per pixel, for every sample the
   number of samples within ``cluster_tol`` grey levels of it (RGB distance, at least
   ``cluster_sigmas`` times the noise), summed over a (2 ``support_px`` + 1)^2 window
   so that the choice is coherent over a region. The
   sample with the largest support is that pixel's background reference. A person who
   stands still for a third of the take leaves two thirds of the samples to the
   background; a person who stays put but moves (breathing, swinging arms) does not
   form one tight cluster, whereas the static background does, up to noise.
3. **Pass 2: exclude the foreground.** Every sample is tested against the reference
   with the chroma-aware test of the ``background`` plugin (``PlateTest``: a shadow of
   the same chromaticity and brightness ratio in [``shadow_min``, ``bright_max``] is
   background), the thresholds raised to ``noise_sigmas`` times the measured noise;
   the masks are opened and dilated by ``dilate_px`` (the blur of the person's edge).
   Where most samples are foreground against the reference, or the reference's cluster
   holds less than ``dominance`` of the samples, the reference may be a person who
   stood still there longer than the background showed (covered in most samples). In
   that region, grown by ``grow_px`` (a person's static parts lie next to the parts
   that move), the background is guessed by inpainting from the surroundings; among
   the samples that have a cluster of their own (support >= 2), the one closest to the
   guess becomes the reference (where the reference is merely the largest cluster,
   only a sample whose colour recurs in ``alt_share`` of the samples: a limb that swept
   by is no background); where most samples differ from the reference (that region's
   guess inpainted from its own surroundings) and no sample comes within ``guess_tol``
   times the cluster tolerance, the guess itself (the background never showed there);
   where the reference is the largest cluster and no sample is near the guess, the
   reference stays (a guess inpainted over all a person's limbs swept is a patchwork).
   "Near" allows ``texture_sigmas`` times the local colour spread of the surroundings
   more (a smooth guess over a tiled floor lies between the tiles' colours; 0 = off).
   The masks are then computed again. Samples marked in ``exclude`` (a person, from the
   other views) take part in no cluster: a background that showed in a minority of the
   samples wins where the other views place the person elsewhere.
4. **Plate.** Per pixel and channel, the median of the full-resolution samples that are
   not foreground there. A pixel that is foreground in every sample (covered all the
   take) is filled by inpainting from its surroundings, and reported.

5. **Other views** (``estimate_plates`` with the cameras and the capture volume): the
   visual hull of every sample's foreground over all views, one view allowed to miss
   (``hull_masks``), is painted back into each view and those pixels are excluded from
   its background (``exclude``); the plates are estimated again. What one view's samples
   kept in its plate but the other views saw as a person is removed.
6. **Static objects** (``remove_static``): a person who stands in the same place for
   the whole take is in every view's plate (the background behind him never shows).
   Colours of a plate that are rare beyond the capture volume's image
   (``plate_anomaly``), intersected over the views (the hull, one view allowed to miss,
   and a view whose samples mostly showed a person there does not veto), make a static
   object in the volume; its image is replaced by the samples that look like the
   background inpainted around it, else by that guess. With ``caps`` the space just
   above each person's top is tested too (``cap_grid``): a head that never moved, in
   front of a wall of its colours, has no rare colour, but its plate pixels differ from
   the background inpainted over that space (the thresholds grown with the local
   texture's spread) in the views, whose hull is then the head.
7. **Floor** (``floor_transfer``): guessed plate pixels on the floor (z = the volume's
   lowest z) are taken from the other views' plates through the floor plane, where at
   least two views agree, or (``lone``) where one view alone sees that floor (a tiled
   floor inpainted is a smear).

The noise figure returned is 1.4826 times the median RGB distance between the background
samples and the plate (over all pixels, grey levels); for Gaussian noise of std s per
channel it is about 2.3 s.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from plugins.silhouette.regions import box_view_mask

__all__ = ["PlateEstimate", "PlateTest", "estimate_plate", "estimate_plates", "hull_masks",
           "cap_grid", "plate_anomaly", "remove_static", "sample_indices", "work_shape"]


class PlateTest:
    """The chroma-aware test against one background image [H,W,3] (uint8 or float
    0..255), with the background's terms computed once.

    With I the pixel and B the background colour (RGB), the brightness distortion is
    a = I.B / B.B and the chromaticity distortion c = |I - a B| (0..255 units). A pixel is
    foreground when c > ``chroma_threshold`` (another colour), or when its brightness is
    outside [``shadow_min``, ``bright_max``] times the background's AND differs by more
    than ``brightness_threshold`` grey levels (after Horprasert et al.). Thresholds may be
    scalars or [H,W] maps (noise-adapted).
    """

    def __init__(self, background: np.ndarray) -> None:
        self.b = np.asarray(background).astype(np.float32) + 1.0  # +1: no division by zero
        self.bb = np.einsum("...c,...c->...", self.b, self.b)  # [H,W] |B|^2
        self.norm_b = np.sqrt(self.bb)

    def gain(self, image: np.ndarray, max_pixels: int = 20000) -> np.ndarray:
        """[3] float32 per-channel gain of ``image`` [H,W,3] against the background: the
        median ratio over a pixel subsample (flicker, auto exposure, white balance
        drift; robust while the people cover less than half of the image). Clipped to
        [0.5, 2]."""
        i = np.asarray(image)
        h, w = i.shape[:2]
        step = max(1, int(np.ceil(np.sqrt(h * w / max_pixels))))
        ratio = (i[::step, ::step].astype(np.float32) + 1.0) / self.b[::step, ::step]
        g = np.median(ratio.reshape(-1, 3), axis=0)
        return np.clip(np.where(np.isfinite(g), g, 1.0), 0.5, 2.0).astype(np.float32)

    def noise(self, image: np.ndarray, max_pixels: int = 20000) -> float:
        """Robust noise of ``image`` [H,W,3] against the background, grey levels: 1.4826
        times the median RGB distance over a pixel subsample (the people are outliers;
        about 2.3 sigma for Gaussian noise of std sigma per channel in both)."""
        h, w = image.shape[:2]
        step = max(1, int(np.ceil(np.sqrt(h * w / max_pixels))))
        d = image[::step, ::step].astype(np.float32) + 1.0 - self.b[::step, ::step]
        return float(1.4826 * np.median(np.sqrt(np.einsum("...c,...c->...", d, d))))

    def _local(self, grey: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray]:
        k = (2 * r + 1,) * 2
        mean = cv2.blur(grey, k)
        return mean, cv2.blur(grey * grey, k) - mean * mean

    def _ncc_background(self, r: int) -> None:
        """The grey background's box mean and variance over (2r+1)^2 windows, cached."""
        if getattr(self, "_ncc_r", None) != r:
            self._gb = self.b.mean(axis=-1)
            self._gb_mean, self._gb_var = self._local(self._gb, r)
            self._ncc_r = r

    def texture_ncc(self, image: np.ndarray, r: int = 2, var_floor: float = 9.0
                    ) -> np.ndarray:
        """[H,W] float32 normalised cross-correlation of the grey image [H,W,3] (float)
        with the grey background over (2r+1)^2 windows; 0 where either window has no
        texture (variance below ``var_floor`` grey levels^2). A shadow keeps the
        background's texture (high correlation), a shirt of a similar colour does not."""
        self._ncc_background(r)
        gi = image.mean(axis=-1)
        mi, vi = self._local(gi, r)
        cov = cv2.blur(gi * self._gb, (2 * r + 1,) * 2) - mi * self._gb_mean
        ok = (vi > var_floor) & (self._gb_var > var_floor)
        return np.where(ok, cov / np.sqrt(np.maximum(vi * self._gb_var, 1e-6)), 0.0)

    def __call__(self, image: np.ndarray, chroma_threshold, brightness_threshold,
                 shadow_min: float, bright_max: float, normalise: bool = False,
                 dim_max: float | None = None, shadow_ncc: float = 0.6,
                 noise_sigmas: float = 0.0, kernels: str = "numpy") -> np.ndarray:
        """[H,W] bool foreground of an RGB image [H,W,3].

        ``normalise`` divides out the image's global per-channel gain against the
        background first (``gain``: flicker, exposure). ``dim_max`` (in (shadow_min, 1))
        also marks pixels darkened to [shadow_min, dim_max) of the background (same
        chroma) as foreground unless the background's texture shows through them
        (``texture_ncc`` >= ``shadow_ncc``: a shadow): a dark grey shirt before a light
        grey wall is not a shadow. ``noise_sigmas`` > 0 raises both thresholds to that
        many times the frame's noise against the background (``noise``).

        ``kernels="numba"`` computes the same mask (bit for bit) with the compiled
        kernels of ``plugins.silhouette.kernels`` for a uint8 image; this numpy code is
        their reference (and runs for float images)."""
        if kernels == "numba" and np.asarray(image).dtype == np.uint8:
            return self._compiled(np.asarray(image), chroma_threshold,
                                  brightness_threshold, shadow_min, bright_max, normalise,
                                  dim_max, shadow_ncc, noise_sigmas)
        i = np.asarray(image).astype(np.float32)
        if normalise:
            i = i * (1.0 / self.gain(image))
        if noise_sigmas > 0:
            floor = noise_sigmas * self.noise(i)
            chroma_threshold = np.maximum(chroma_threshold, floor)
            brightness_threshold = np.maximum(brightness_threshold, floor)
        ones = np.ones((1, 3), dtype=np.float32)
        ib = cv2.transform(cv2.multiply(i, self.b), ones)  # I.B; OpenCV sums the channels
        ii = cv2.transform(cv2.multiply(i, i), ones)  # |I|^2
        bb = self.bb
        # chromaticity distortion c = |I - a B| with a = I.B / B.B: c^2 = |I|^2 - (I.B)^2/B.B
        chroma = (ii - ib * ib / bb) > np.square(chroma_threshold)
        # brightness outside [shadow_min, bright_max] B and |a - 1| |B| > threshold
        out_of_range = (ib < shadow_min * bb) | (ib > bright_max * bb)
        differs = np.abs(ib - bb) > np.multiply(brightness_threshold, self.norm_b)
        if dim_max is not None and dim_max > shadow_min:
            dim = (ib < dim_max * bb) & ~out_of_range & differs & ~chroma
            if dim.any():  # not a shadow unless the background's texture shows through
                # the best correlation nearby: a shadow's edge and its weakly textured
                # spots take that of the shadow next to them
                dim &= cv2.dilate(self.texture_ncc(i), np.ones((3, 3), np.uint8)) < shadow_ncc
                out_of_range |= dim
        return chroma | (out_of_range & differs)

    def _compiled(self, image: np.ndarray, chroma_threshold, brightness_threshold,
                  shadow_min: float, bright_max: float, normalise: bool,
                  dim_max: float | None, shadow_ncc: float, noise_sigmas: float
                  ) -> np.ndarray:
        """``__call__`` with the compiled kernels (uint8 image [H,W,3]): the same
        arithmetic, in fewer passes; the thresholds' numpy promotions are decided here
        so that the kernels compare in the type the reference does."""
        from plugins.silhouette import kernels as k

        h, w = image.shape[:2]
        step = max(1, int(np.ceil(np.sqrt(h * w / 20000))))  # gain's / noise's subsample
        inv = np.ones(3, np.float32)
        if normalise:
            g = k.gain_medians(image, self.b, step)
            g = np.clip(np.where(np.isfinite(g), g, 1.0), 0.5, 2.0).astype(np.float32)
            inv = 1.0 / g
        if noise_sigmas > 0:
            floor = noise_sigmas * float(1.4826 * np.float32(
                k.noise_median(image, inv, normalise, self.b, step)))
            chroma_threshold = np.maximum(chroma_threshold, floor)
            brightness_threshold = np.maximum(brightness_threshold, floor)
        # the reference compares float32 terms with these; numpy promotes to float64 for
        # a numpy float64 scalar or array and stays in float32 for a Python float
        c2 = np.square(chroma_threshold)
        c2 = np.asarray(c2).astype(np.result_type(self.bb, c2)).astype(np.float64)
        bright32 = np.result_type(brightness_threshold, self.norm_b) == np.float32
        bright = np.asarray(brightness_threshold, dtype=np.float64)
        use_dim = dim_max is not None and dim_max > shadow_min
        fg = np.empty((h, w), np.uint8)
        dim = np.empty((h, w), np.uint8)
        if c2.ndim or bright.ndim:  # threshold maps: one value per pixel
            c2, bright = (np.ascontiguousarray(np.broadcast_to(a, (h, w))).ravel()
                          for a in (c2, bright))
        if getattr(self, "_planes", None) is None:  # planes: the test loop vectorises
            self._planes = tuple(np.ascontiguousarray(self.b[..., c]).ravel()
                                 for c in range(3)) + (
                np.ascontiguousarray(self.bb).ravel(),
                np.ascontiguousarray(self.norm_b).ravel())
        # the kernel compares float32 with the largest float32 <= c2 (the same outcome)
        c2 = np.asarray(c2)
        c2_32 = c2.astype(np.float32)
        c2_32 = np.where(c2_32.astype(np.float64) > c2,
                         np.nextafter(c2_32, np.float32(-np.inf)), c2_32)
        ndim = k.plate_test(np.ascontiguousarray(image).reshape(-1), inv, *self._planes,
                            c2_32.reshape(-1), bright.reshape(-1), bool(bright32),
                            float(shadow_min), float(bright_max),
                            float(dim_max) if use_dim else 0.0, fg.ravel(), dim.ravel())
        if ndim:  # the texture test, from OpenCV's box sums as texture_ncc has them
            r = 2  # texture_ncc's window radius
            self._ncc_background(r)
            # only around the dim pixels: the correlation's 3x3 maximum there needs the
            # box sums 1 pixel beyond them, each of which sees r pixels further; a window
            # that far beyond the dim pixels (clipped to the image: there OpenCV's border
            # rule is the whole image's) gives OpenCV's sums bit for bit (exact in float64)
            x, y, bw, bh = cv2.boundingRect(dim)
            y0, x0 = max(0, y - 1 - r), max(0, x - 1 - r)
            y1, x1 = min(h, y + bh + 1 + r), min(w, x + bw + 1 + r)
            gi, gi2, gx = (np.empty((y1 - y0, x1 - x0), np.float32) for _ in range(3))
            k.grey_terms(image, inv, self._gb, y0, x0, gi, gi2, gx)
            box = (2 * r + 1,) * 2
            win = np.s_[y0:y1, x0:x1]
            k.shadow_fill(dim[win], cv2.blur(gi, box), cv2.blur(gi2, box),
                          cv2.blur(gx, box), self._gb_mean[win], self._gb_var[win], 9.0,
                          float(shadow_ncc), fg[win])
        return fg.view(bool)


@dataclass
class PlateEstimate:
    """One camera's estimated plate.

    Attributes:
        plate: [H,W,3] uint8 RGB background.
        foreground: [K,h,w] bool per-sample foreground found by pass 2 (working size).
        covered: [h,w] float, share of the samples that are foreground at each pixel.
        filled: share of the plate's pixels that were foreground in every sample and
            were inpainted.
        noise: robust noise of the samples against the plate, grey levels (RGB distance).
        guessed: [H,W] bool, the plate's pixels that no sample showed (inpainted), or
            None.
    """

    plate: np.ndarray
    foreground: np.ndarray
    covered: np.ndarray
    filled: float
    noise: float
    guessed: np.ndarray | None = None


def sample_indices(num_frames: int, k: int) -> np.ndarray:
    """[<=k] frame indices spread evenly over ``0..num_frames-1`` (first and last
    included, no repeats)."""
    if num_frames <= 0:
        return np.zeros(0, dtype=np.int64)
    k = max(1, min(int(k), int(num_frames)))
    return np.unique(np.round(np.linspace(0, num_frames - 1, k)).astype(np.int64))


def _disc(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _spread(image: np.ndarray, region: np.ndarray, r: int = 4) -> np.ndarray:
    """[h,w] float32 local colour spread of ``image`` [h,w,3] uint8 (RGB std over
    (2r+1)^2 windows, grey levels), inpainted into ``region`` [h,w] uint8 from around it
    (what the texture there would have been)."""
    f = image.astype(np.float32)
    k = (2 * r + 1,) * 2
    mean = cv2.blur(f, k)
    var = np.maximum(cv2.blur(f * f, k) - mean * mean, 0.0).sum(axis=-1)
    sd = np.sqrt(var)
    if region.any():
        top = max(float(sd.max()), 1e-3)
        sd8 = np.clip(sd * (255.0 / top), 0, 255).astype(np.uint8)
        # from windows clear of the region (theirs mix in the region's colours)
        sd8 = cv2.inpaint(sd8, cv2.dilate(region, _disc(r)), 5, cv2.INPAINT_TELEA)
        sd = sd8.astype(np.float32) * (top / 255.0)
    return sd


def _masked_median(samples: np.ndarray, valid: np.ndarray, rows: int = 128) -> np.ndarray:
    """Per-pixel, per-channel median of samples [K,H,W,3] uint8 over the samples where
    valid [K,H,W] is True (the lower middle for an even count); 0 where none is valid.
    Invalid values sort last (256), so the median is an index into the sorted stack."""
    k, h, w, _ = samples.shape
    out = np.zeros((h, w, 3), np.uint8)
    for y0 in range(0, h, rows):  # row bands bound the uint16 copy's memory
        s = samples[:, y0:y0 + rows].astype(np.uint16)
        v = valid[:, y0:y0 + rows]
        s[~v] = 256
        s.sort(axis=0)
        n = v.sum(axis=0)  # [h,w]
        mid = np.maximum(n - 1, 0) // 2
        band = np.take_along_axis(s, mid[None, :, :, None].repeat(3, axis=3), axis=0)[0]
        out[y0:y0 + rows] = np.where(band > 255, 0, band).astype(np.uint8)
    return out


def estimate_plate(
    samples: np.ndarray,
    work_size: int = 320,
    blur_px: int = 1,
    cluster_tol: float = 12.0,
    cluster_sigmas: float = 3.0,
    support_px: int = 2,
    chroma_threshold: float = 14.0,
    brightness_threshold: float = 25.0,
    shadow_min: float = 0.4,
    bright_max: float = 1.25,
    noise_sigmas: float = 3.0,
    open_px: int = 1,
    dilate_px: int = 3,
    dominance: float = 0.85,
    guess_tol: float = 3.0,
    grow_px: int = 8,
    alt_share: float = 0.2,
    texture_sigmas: float = 0.0,
    exclude: np.ndarray | None = None,
) -> PlateEstimate:
    """Estimate one camera's background plate from samples [K,H,W,3] uint8 RGB frames
    spread over the take (see the module docstring; sizes in pixels of the working
    image, colours in grey levels 0..255). ``exclude`` [K,h,w] bool (working size)
    marks samples' pixels known to show a person (from the other views: ``hull_masks``);
    they never become background, and a pixel excluded in every sample is inpainted."""
    samples = np.asarray(samples)
    if samples.ndim != 4 or samples.shape[-1] != 3 or samples.dtype != np.uint8:
        raise ValueError(f"samples must be [K,H,W,3] uint8, got {samples.shape} {samples.dtype}")
    k, h, w, _ = samples.shape
    scale = min(1.0, float(work_size) / max(h, w))
    size = (max(1, round(w * scale)), max(1, round(h * scale)))  # cv2 (width, height)

    def small(img: np.ndarray) -> np.ndarray:
        if blur_px > 0:
            img = cv2.GaussianBlur(img, (2 * blur_px + 1,) * 2, 0)
        if scale < 1.0:
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        return img.astype(np.float32)

    g = np.stack([small(s) for s in samples])  # [K,h,w,3] float32
    # per-sample, per-channel gain against the temporal median (flicker / exposure), a
    # robust ratio on a subsample (~20k pixels suffice)
    sub = max(1, int(np.ceil(np.sqrt(g.shape[1] * g.shape[2] / 2e4))))
    gs = g[:, ::sub, ::sub]
    med = np.median(gs, axis=0)
    gain = np.median((gs / (med + 1.0)).reshape(k, -1, 3), axis=1)  # [K,3]
    gain = np.where(np.isfinite(gain) & (gain > 0.2), gain, 1.0).astype(np.float32)
    g /= gain[:, None, None, :]
    # noise from differences of temporal neighbours (mostly background pixels)
    if k >= 2:
        d = np.linalg.norm(g[1:, ::sub, ::sub] - g[:-1, ::sub, ::sub], axis=-1)
        sigma0 = float(1.4826 * np.median(d)) / np.sqrt(2.0)
    else:
        sigma0 = 0.0
    tol = max(float(cluster_tol), cluster_sigmas * sigma0)

    if exclude is not None and exclude.shape != (k, size[1], size[0]):
        raise ValueError(f"exclude has shape {exclude.shape}, expected {(k, size[1], size[0])}")
    # the samples that may show the background at each pixel (the other views did not
    # see a person there): only they form clusters, so a background that showed in a
    # minority of the samples wins where the other views place the person elsewhere
    free = None if exclude is None else ~np.asarray(exclude, dtype=bool)

    def cluster_sizes() -> np.ndarray:
        """[K,h,w] per sample: the free samples within tol of it (0 if excluded)."""
        out = np.zeros(g.shape[:3], np.float32)
        for i in range(k):  # a loop over samples; each step is vectorised over the image
            diff = g[i:] - g[i]
            near = np.einsum("...c,...c->...", diff, diff) < tol * tol  # [K-i,h,w]
            if free is not None:
                near &= free[i:] & free[i]
            out[i] += near.sum(axis=0)
            out[i + 1:] += near[1:]
        return out

    # pass 1: support of every sample = samples within tol, summed over a window
    support = cluster_sizes()
    if support_px > 0:
        ksz = (2 * support_px + 1,) * 2
        support = np.stack([cv2.blur(s, ksz) for s in support])
    best = np.argmax(support, axis=0)  # [h,w]
    ref = np.take_along_axis(g, best[None, :, :, None].repeat(3, axis=3), axis=0)[0]

    # pass 2: foreground of every sample against the reference, noise-adapted
    thr = dict(chroma_threshold=max(chroma_threshold, noise_sigmas * sigma0),
               brightness_threshold=max(brightness_threshold, noise_sigmas * sigma0),
               shadow_min=shadow_min, bright_max=bright_max)

    def foreground(reference: np.ndarray) -> np.ndarray:
        test = PlateTest(reference)
        out = np.stack([test(gi, **thr) for gi in g]).astype(np.uint8)
        for i in range(k):
            m = out[i]
            if open_px > 0:
                m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disc(open_px))
            if dilate_px > 0:
                m = cv2.dilate(m, _disc(dilate_px))
            out[i] = m
        out = out.astype(bool)
        return out if exclude is None else out | exclude

    nfree = k if free is None else free.sum(axis=0)  # [h,w] samples that may be background

    def free_covered(fg: np.ndarray) -> np.ndarray:
        """[h,w] share of the free samples that are foreground (1 where none is free)."""
        if free is None:
            return fg.mean(axis=0)
        return np.where(nfree > 0, (fg & free).sum(axis=0) / np.maximum(nfree, 1), 1.0)

    fg = foreground(ref)
    covered = free_covered(fg)
    # where the reference differs from most samples, it may be a person who stood still
    # longer than the background showed there: among the samples with some support,
    # take the one closest to the background interpolated from the surroundings
    kfree = np.float32(k) if free is None else np.maximum(
        cv2.blur(nfree.astype(np.float32), (2 * support_px + 1,) * 2)
        if support_px > 0 else nfree.astype(np.float32), 1.0)
    dominant = np.take_along_axis(support, best[None], axis=0)[0] / kfree  # window mean
    ambiguous = ((covered > 0.5) | (dominant < dominance)).astype(np.uint8)
    if ambiguous.any() and ambiguous.mean() < 0.5:
        ambiguous = cv2.dilate(ambiguous, _disc(max(1, grow_px)))
        ref8 = np.clip(ref, 0, 255).astype(np.uint8)
        guess = cv2.inpaint(ref8, ambiguous, 5, cv2.INPAINT_TELEA).astype(np.float32)
        # where most samples differ from the reference (grown), the guess from the
        # nearest surroundings of that region alone: the region where the reference is
        # merely the largest cluster keeps its own colours as the guess's source
        outlier = cv2.dilate((covered > 0.5).astype(np.uint8), _disc(max(1, grow_px)))
        if outlier.any():
            near_guess = cv2.inpaint(ref8, outlier, 5, cv2.INPAINT_TELEA).astype(np.float32)
            guess = np.where(outlier[..., None] > 0, near_guess, guess)
        outlier = outlier > 0
        dist = np.stack([np.linalg.norm(gi - guess, axis=-1) for gi in g])  # [K,h,w]
        raw_support = support if support_px == 0 else None
        if raw_support is None:  # unsmoothed support: the sample's own cluster size
            raw_support = cluster_sizes()
        # where most samples differ from the reference, any colour of its own cluster may
        # be the background; where the reference is the largest cluster, an alternative
        # must recur (alt_share of the samples): a limb that passed by is no background
        dist[(raw_support < 2) | ((raw_support < alt_share * nfree) & ~outlier[None])] = np.inf
        if support_px > 0:
            ksz = (2 * support_px + 1,) * 2
            dist = np.stack([cv2.blur(np.minimum(d, 1e4), ksz) for d in dist])
        alt = np.argmin(dist, axis=0)
        amb = ambiguous > 0
        # an inpainted guess is smooth: over a textured background (a tiled floor) it
        # lies between the texture's colours, so the tolerance grows with the texture's
        # local spread in the surroundings (inpainted into the region like the guess)
        slack = texture_sigmas * _spread(ref8, ambiguous) if texture_sigmas > 0 else 0.0
        near = dist.min(axis=0) <= guess_tol * tol + slack
        # no candidate near the guess: the reference stays where it is the largest
        # cluster (the limbs swept there, the background showed in most samples; an
        # inpainted guess over a region that large is a patchwork of its surroundings)
        best = np.where(amb & near, alt, best)
        ref = np.take_along_axis(g, best[None, :, :, None].repeat(3, axis=3), axis=0)[0]
        # no sample near the guess where most samples differ from the reference: the
        # background never showed there; keep the guess
        unseen = amb & ~near & outlier
        ref = np.where(unseen[..., None], guess, ref)
        fg = foreground(ref)
    covered = fg.mean(axis=0)

    # the plate: median of the background samples at full resolution
    if scale < 1.0:
        valid = np.stack([cv2.resize((~f).astype(np.uint8), (w, h),
                                     interpolation=cv2.INTER_NEAREST) for f in fg]).astype(bool)
    else:
        valid = ~fg
    full_gain = gain[:, None, None, :]
    if np.any(np.abs(gain - 1.0) > 0.01):
        samples = np.clip(samples / full_gain, 0, 255).astype(np.uint8)
    plate = _masked_median(samples, valid)
    none = ~valid.any(axis=0)
    filled = float(none.mean())
    if none.any():
        plate = cv2.inpaint(plate, none.astype(np.uint8), 5, cv2.INPAINT_TELEA)
    # noise of the background samples against the plate (a subsample of pixels)
    step = max(1, int(np.sqrt(h * w / 2e5)))
    diff = np.linalg.norm(samples[:, ::step, ::step].astype(np.float32)
                          - plate[None, ::step, ::step].astype(np.float32), axis=-1)
    bg = diff[valid[:, ::step, ::step]]
    noise = float(1.4826 * np.median(bg)) if bg.size else 0.0
    return PlateEstimate(plate=plate, foreground=fg, covered=covered, filled=filled,
                         noise=noise, guessed=none)


def work_shape(height: int, width: int, work_size: int) -> tuple[int, int]:
    """(h, w) of the statistics image of ``estimate_plate`` for a [height,width] view."""
    scale = min(1.0, float(work_size) / max(height, width))
    return max(1, round(height * scale)), max(1, round(width * scale))


def hull_masks(cams: Sequence, foreground: Sequence[np.ndarray], bounds: np.ndarray,
               voxel: float = 0.05, misses: int = 1, min_top: float | None = None,
               columns: tuple[float, float, float] | None = None) -> list[np.ndarray]:
    """Per view [K,h,w] bool: where the visual hull of every sample projects.

    ``foreground`` holds per view the samples' foreground [K,h,w] (working size, any
    h, w per view: the calibration is scaled). A point of a grid of ``voxel`` metres over
    ``bounds`` [2,3] is occupied in sample k when it projects into the foreground of all
    views but ``misses`` (a view that lost the person there, e.g. because its plate holds
    him; outside a view's image counts as foreground). The occupied points are painted
    back into every view, dilated by the voxel's footprint. The projections are computed
    once; each sample is a gather per view (vectorised over the grid). With ``min_top``
    (metres above ``bounds``' floor), occupied components (26-connected) whose top stays
    below it are dropped: nothing a person is (a patch of floor the views disagree on).
    With ``columns`` = (legs_top, person_top, grow) in metres, a component standing on
    the floor whose top stays below ``legs_top`` is a person's legs without the upper
    body (``person_columns``): the prism over its footprint, widened by ``grow``, up to
    ``person_top`` above the floor is occupied too.
    """
    lo = np.asarray(bounds, dtype=np.float64)[0]
    axes, flat, inside, radius = _grid_views(cams, [fg.shape[1:] for fg in foreground],
                                             bounds, voxel)
    n = len(cams)
    k = foreground[0].shape[0]
    need = max(1, n - int(misses))
    out = [np.zeros_like(np.asarray(fg, dtype=bool)) for fg in foreground]
    for t in range(k):  # a loop over samples; each step is vectorised over the grid
        occ = _occupied(foreground, t, flat, inside, need)
        if min_top is not None and occ.any():
            occ = _tall(occ, [len(a) for a in axes], axes[2], float(lo[2]) + min_top)
        if columns is not None and occ.any():
            occ = person_columns(occ, [len(a) for a in axes], axes[2] - float(lo[2]),
                                 voxel, *columns)
        for v in range(n):
            out[v][t] = _paint(occ, flat[v], inside[v], radius[v], out[v].shape[1:])
    return out


def _grid_views(cams: Sequence, shapes: Sequence[tuple[int, int]], bounds: np.ndarray,
                voxel: float) -> tuple[list[np.ndarray], list[np.ndarray],
                                       list[np.ndarray], list[int]]:
    """The grid of ``voxel`` metres over ``bounds`` [2,3] and its projections: axes (3
    arrays of voxel centres, metres), per view the flat pixel index [P] of every grid
    point in an image of ``shapes[v]`` = (h, w) (the calibration scaled), whether it
    lies in front of the camera inside that image [P] bool, and a voxel's footprint
    radius there (pixels, at the median depth)."""
    lo, hi = np.asarray(bounds, dtype=np.float64)
    axes = [np.arange(a + voxel / 2, b, voxel) for a, b in zip(lo, hi, strict=True)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    flat, inside, radius = [], [], []
    for cam, (h, w) in zip(cams, shapes, strict=True):
        uv, depth = cam.project_with_depth(pts)
        u = np.round(uv[:, 0] * w / cam.width).astype(np.int64)
        r = np.round(uv[:, 1] * h / cam.height).astype(np.int64)
        ok = (depth > 0) & (u >= 0) & (u < w) & (r >= 0) & (r < h)
        flat.append(np.where(ok, r * w + u, 0))
        inside.append(ok)
        f = float(cam.K[0, 0]) * w / cam.width
        radius.append(int(np.ceil(0.7 * f * voxel / float(np.median(depth[depth > 0])))))
    return axes, flat, inside, radius


def _occupied(foreground: Sequence[np.ndarray], t: int, flat: list[np.ndarray],
              inside: list[np.ndarray], need: int) -> np.ndarray:
    """[P] bool: grid points in sample ``t``'s foreground of at least ``need`` views
    (outside a view's image counts as foreground)."""
    votes = np.zeros(len(flat[0]), np.int16)
    for v in range(len(flat)):
        votes += (foreground[v][t].reshape(-1)[flat[v]] | ~inside[v])
    return votes >= need


def _paint(occ: np.ndarray, flat: np.ndarray, inside: np.ndarray, radius: int,
           shape: tuple[int, int]) -> np.ndarray:
    """[h,w] bool image of the occupied grid points ``occ`` [P] in one view, dilated by
    the voxel's footprint ``radius`` (pixels)."""
    h, w = shape
    m = np.zeros(h * w, np.uint8)
    m[flat[occ & inside]] = 1
    m = m.reshape(h, w)
    if radius > 0:
        m = cv2.dilate(m, _disc(radius))
    return m > 0


def _component_heights(grid: np.ndarray, zs: np.ndarray, lowest: bool = False
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """26-connected labels of ``grid`` [X,Y,Z] bool (0 = empty) and per label (entry 0:
    the empty space) the height of its highest voxel centre (at least 0), and with
    ``lowest`` of its lowest (``zs`` [Z], metres)."""
    import cc3d

    lab = cc3d.connected_components(grid, connectivity=26)
    n = int(lab.max())
    z = np.broadcast_to(zs[None, None, :], lab.shape)
    high = np.zeros(n + 1, dtype=np.float64)
    np.maximum.at(high, lab.ravel(), z.ravel())
    if not lowest:
        return lab, high, None
    low = np.full(n + 1, np.inf)
    np.minimum.at(low, lab.ravel(), z.ravel())
    return lab, high, low


def _tall(occ: np.ndarray, shape: list[int], zs: np.ndarray, top: float) -> np.ndarray:
    """``occ`` [X*Y*Z] bool (C order over ``shape``) without the 26-connected components
    whose highest voxel centre (``zs`` [Z], metres) is below ``top``."""
    lab, high, _ = _component_heights(occ.reshape(shape), zs)
    if len(high) == 1:
        return occ
    keep = high >= top
    keep[0] = False
    return keep[lab].reshape(-1)


def person_columns(occ: np.ndarray, shape: list[int], zs: np.ndarray, voxel: float,
                   legs_top: float, person_top: float, grow: float) -> np.ndarray:
    """``occ`` [X*Y*Z] bool (C order over ``shape``; ``zs`` [Z] voxel centre heights above
    the floor, metres) with each leg-only component extended upward: a 26-connected
    component that reaches the floor (its lowest centre within two voxels of it) and
    whose top stays below ``legs_top`` is a still person's legs, his upper body in every
    plate (no view told it from the wall behind); the prism over its footprint, dilated
    by ``grow`` metres, from the floor up to ``person_top`` is occupied too, so that the
    plates are re-guessed there from around it."""
    grid = occ.reshape(shape)
    lab, high, low = _component_heights(grid, zs, lowest=True)
    if len(high) == 1:
        return occ
    legs = (low <= 2 * voxel) & (high < legs_top)
    legs[0] = False
    if not legs.any():
        return occ
    foot = legs[lab].any(axis=2).astype(np.uint8)  # [X,Y] footprints of all leg parts
    r = max(1, round(grow / voxel))
    foot = cv2.dilate(foot, _disc(r)) > 0
    out = grid.copy()
    out[foot[:, :, None] & (zs <= person_top)[None, None, :]] = True
    return out.reshape(-1)


CAP_TEXTURE = 2.0  # cap test: threshold slack per grey level of the local colour spread


def cap_grid(occ: np.ndarray, zs: np.ndarray, voxel: float,
             caps: tuple[float, float, float, float], crown: float = 0.15) -> np.ndarray:
    """[X,Y,Z] bool: the space just above each person's top in ``occ`` [X,Y,Z] bool (a
    grid of ``voxel`` metres, ``zs`` [Z] its centres' heights above the floor), where a
    plate may hold his head.

    ``caps`` = (lowest top, highest top, height, grow), metres. Per floor column the top
    of its points that stand on the floor (a run up from its first two voxels); a column
    whose top is between the first two values and within ``crown`` of the highest top
    around it (``crown`` metres, horizontally) is a person's crown: a person who may have
    lost his head (a head that never moved, in front of a wall of its colours, is in
    every plate). The space over the crowns, widened by ``grow``, from just above the
    local top up to ``height`` higher. Columns, not components: the hull of people
    standing close joins them."""
    grounded = np.cumprod(occ | (zs <= 2 * voxel)[None, None, :], axis=2).astype(bool)
    grounded &= occ & occ[:, :, :2].any(axis=2, keepdims=True)
    # heights as voxel indices (exact comparisons): the top voxel of each column, -1: none
    top = np.where(grounded.any(axis=2), grounded.sum(axis=2) - 1, -1).astype(np.int32)
    top_lo, top_hi, height, grow = caps
    z = np.arange(len(zs))
    tall = (top >= 0) & (zs[np.maximum(top, 0)] >= top_lo) & (zs[np.maximum(top, 0)] < top_hi)
    c = round(crown / voxel)
    around = cv2.dilate(top.astype(np.float32), _disc(max(1, c)))
    crowns = tall & (top >= around - c)
    if not crowns.any():
        return np.zeros_like(occ)
    g = max(1, round(grow / voxel))
    foot = cv2.dilate(crowns.astype(np.uint8), _disc(g)) > 0
    base = cv2.dilate(np.where(crowns, top, -1).astype(np.float32), _disc(g)).astype(np.int32)
    rise = max(1, round(height / voxel))
    return (foot[:, :, None] & (z[None, None, :] > base[:, :, None])
            & (z[None, None, :] <= base[:, :, None] + rise))


def _cap_anomalies(cams: Sequence, ests: list, smalls: list[np.ndarray],
                   anomalies: list[np.ndarray], loose: list[np.ndarray],
                   bounds: np.ndarray, voxel: float, misses: int,
                   caps: tuple[float, float, float, float], tests: Callable
                   ) -> list[np.ndarray]:
    """Per view [h,w] bool: the plate's pixels (``smalls``, working size) in the image of
    the space above a person's top (``cap_grid``) that differ from the plate inpainted
    over that image (``tests(e)``: the test's thresholds). The persons: the static
    objects' hull (``loose``, all views but ``misses``, and ``anomalies`` of two views)
    and what the samples' hull holds in at least half of them."""
    lo = np.asarray(bounds, dtype=np.float64)[0]
    shapes = [p.shape[:2] for p in smalls]
    axes, flat, inside, radius = _grid_views(cams, shapes, bounds, voxel)
    n = len(cams)
    need = max(1, n - int(misses))
    occ = (_occupied(loose, 0, flat, inside, need)
           & _occupied([a[None] for a in anomalies], 0, flat, inside, min(2, n)))
    fgs = [e.foreground for e in ests]
    k = fgs[0].shape[0]
    share = sum(_occupied(fgs, t, flat, inside, need).astype(np.int32) for t in range(k))
    occ |= np.asarray(share) >= 0.5 * k
    zs = axes[2] - float(lo[2])
    cap = cap_grid(occ.reshape([len(a) for a in axes]), zs, voxel, caps).reshape(-1)
    out = []
    for v, (e, p) in enumerate(zip(ests, smalls, strict=True)):
        img = _paint(cap, flat[v], inside[v], radius[v], shapes[v])
        if not img.any():
            out.append(img)
            continue
        hole = cv2.dilate(img.astype(np.uint8), _disc(2))
        guess = cv2.inpaint(p, hole, 5, cv2.INPAINT_TELEA)
        # an inpainted guess over a texture (floor tiles behind the head's space) lies
        # between its colours: the thresholds grow with the surroundings' spread
        slack = CAP_TEXTURE * _spread(p, hole)
        thr = tests(e)
        thr["chroma_threshold"] = thr["chroma_threshold"] + slack
        thr["brightness_threshold"] = thr["brightness_threshold"] + slack
        out.append(PlateTest(guess)(p, **thr) & img)
    return out


def estimate_plates(frame: Callable[[int], object], num_frames: int, num_views: int,
                    num_samples: int = 24, cams: Sequence | None = None,
                    bounds: np.ndarray | None = None, hull_passes: int = 1,
                    hull_voxel: float = 0.05, static_objects: bool = True,
                    floor: bool = True, floor_consistency: bool = True,
                    columns: tuple[float, float, float] | None = None,
                    caps: tuple[float, float, float, float] | None = None,
                    floor_one_view: bool = True, **params
                    ) -> tuple[list[PlateEstimate], np.ndarray]:
    """Plates of every view from ``num_samples`` frames spread over the take.

    Args:
        frame: ``frame(i)`` -> a ``MultiViewFrame`` (``.images`` [N,H,W,3] uint8 RGB) or
            directly the images; ``SequenceInfo.frame`` fits.
        num_frames: frames in the take.
        num_views: N, the cameras.
        num_samples: K, frames sampled evenly over the whole take.
        cams, bounds: the cameras and the capture volume [2,3] (metres). With both, and
            ``hull_passes`` > 0, the plates are refined with the other views: per sample,
            the visual hull of the views' foreground (``hull_masks``) is painted back into
            every view and those pixels are excluded from its background, then the plates
            are estimated again (plates -> hull -> plates, ``hull_passes`` times). This
            removes what a person covered in one view's samples but the others saw.
        hull_voxel: the hull grid's voxel size, metres.
        static_objects: with the hull refinement, also remove from the plates what
            stood still in the capture volume for the whole take (``remove_static``);
            ``columns``: its columns above leg-only components (``hull_masks``);
            ``caps``: the space above still persons' tops is tested (``cap_grid``).
        floor_consistency: ... found also where the other views agree on the floor behind
            it and the plate does not (``floor_anomaly``), not only by rare colours.
        floor: with the hull refinement, fill the plates' guessed floor pixels from the
            other views through the floor plane (the volume's lowest z;
            ``floor_transfer``); ``floor_one_view``: also where one other view alone
            sees that floor (``floor_transfer``'s ``lone``).
        params: ``estimate_plate`` keywords.

    Returns:
        one ``PlateEstimate`` per view, and the sampled frame indices [K].
    """
    idx = sample_indices(num_frames, num_samples)
    if len(idx) == 0:
        raise ValueError("the take has no frames to estimate plates from")
    views: list[list[np.ndarray]] = [[] for _ in range(num_views)]
    for i in idx.tolist():
        fr = frame(i)
        images = getattr(fr, "images", fr)
        if len(images) != num_views:
            raise ValueError(f"frame {i} has {len(images)} views, expected {num_views}")
        for v in range(num_views):
            views[v].append(np.asarray(images[v]))
    stacks = [np.stack(s) for s in views]
    ests = [estimate_plate(s, **params) for s in stacks]
    use_hull = (cams is not None and bounds is not None and num_views >= 3
                and np.asarray(bounds).shape == (2, 3)
                and bool(np.all(np.asarray(bounds)[1] > np.asarray(bounds)[0])))
    for _ in range(int(hull_passes) if use_hull else 0):
        masks = hull_masks(cams, [e.foreground for e in ests], bounds, voxel=hull_voxel,
                           misses=1 if num_views >= 5 else 0)
        ests = [estimate_plate(s, exclude=m, **params)
                for s, m in zip(stacks, masks, strict=True)]
    if static_objects and use_hull and int(hull_passes) > 0:
        ests = remove_static(stacks, ests, cams, bounds, voxel=hull_voxel,
                             misses=1 if num_views >= 5 else 0, floor=floor_consistency,
                             columns=columns, caps=caps,
                             work_size=params.get("work_size", 320), **{
                                 k: params[k] for k in _TEST_KEYS if k in params})
    if floor and use_hull and int(hull_passes) > 0:
        ests = floor_transfer(ests, cams, float(np.asarray(bounds)[0, 2]),
                              lone=floor_one_view)
    return ests, idx


_TEST_KEYS = ("chroma_threshold", "brightness_threshold", "shadow_min", "bright_max",
              "noise_sigmas")


def plate_anomaly(plate: np.ndarray, inside: np.ndarray, bins: int = 32,
                  rare: float = 1e-3) -> np.ndarray:
    """[h,w] bool: the pixels of ``plate`` [h,w,3] uint8 inside the capture volume's image
    (``inside`` [h,w] bool) whose colour is rare outside it.

    Beyond the volume's image there is only the background (the room, the backdrop,
    clutter); a colour that (with its neighbours on a ``bins``^3 RGB grid) covers less
    than ``rare`` of those pixels is something else: a person the plate holds. All False
    when the volume fills nearly the whole view (no background to learn from; such a
    view does not veto the hull)."""
    out = np.zeros(plate.shape[:2], dtype=bool)
    outside = ~inside
    if outside.mean() < 0.05:
        return out
    q = (plate.astype(np.int32) * bins) // 256
    code = (q[..., 0] * bins + q[..., 1]) * bins + q[..., 2]
    hist = np.bincount(code[outside], minlength=bins ** 3).astype(np.float32)
    hist = hist.reshape(bins, bins, bins)
    padded = np.pad(hist, 1)  # the 27 neighbouring cells (quantisation edges)
    near = sum(padded[1 + a:1 + a + bins, 1 + b:1 + b + bins, 1 + c:1 + c + bins]
               for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1))
    share = near.reshape(-1)[code] / float(outside.sum())
    return (share < rare) & inside


def _floor_points(cam, px: np.ndarray, floor_z: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the rays of pixels px [M,2] float64 (x, y; ``cam``'s full-size pixels) meet
    the floor plane z = ``floor_z``: points [M,3] (metres; the camera centre where they
    do not) and hit [M] bool (in front of the camera, within 100 m)."""
    origin, dirs = cam.ray(px)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (floor_z - origin[2]) / dirs[:, 2]
    hit = np.isfinite(t) & (t > 0) & (t < 100.0)  # rays near the horizon: no floor
    return origin + np.where(hit, t, 0.0)[:, None] * dirs, hit


def _plate_colours(cam, plate: np.ndarray, pts: np.ndarray, working: bool
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The colours of plate [h,w,3] float32 of camera ``cam`` where it sees world points
    pts [M,3] (metres): val [M,3] (meaningful where ok), ok [M] bool (in front of the
    camera, in the image) and the pixel read, qy, qx [M] int64 (clipped into the plate).

    ``working``: the plate is at a working size (``work_shape``), its pixel the rounded
    projection scaled by (w / cam.width, h / cam.height), in the image when that pixel
    is; else at the camera's size, in the image by ``Camera.in_image``."""
    h, w = plate.shape[:2] if working else (cam.height, cam.width)
    uv, depth = cam.project_with_depth(pts)
    # NaN / far-off pixels are not ok; clip before the cast (no overflow)
    fin = np.clip(np.nan_to_num(uv, nan=-1.0, posinf=-1.0, neginf=-1.0), -1.0,
                  float(max(cam.width, cam.height)) + 1.0)
    x, y = fin[:, 0], fin[:, 1]
    if working:
        x, y = x * w / cam.width, y * h / cam.height
    qx, qy = np.round(x).astype(np.int64), np.round(y).astype(np.int64)
    ok = (depth > 0) & (qx >= 0) & (qx < w) & (qy >= 0) & (qy < h)
    if not working:  # in_image implies the rounded test, which alone would also take
        ok &= cam.in_image(uv)  # x = w - 0.5 for an odd w (round half to even)
    qx, qy = np.clip(qx, 0, w - 1), np.clip(qy, 0, h - 1)
    return plate[qy, qx], ok, qy, qx


def floor_anomaly(smalls: Sequence[np.ndarray], cams: Sequence, bounds: np.ndarray,
                  agree_tol: float = 20.0, differ_tol: float = 40.0, margin: float = 10.0,
                  min_px: int = 12, min_agree: float = 0.75) -> list[np.ndarray]:
    """Per view [h,w] bool: plate pixels (working size, ``smalls`` [h,w,3] uint8 per view)
    whose ray meets the floor under the capture volume where the other views agree on a
    colour the plate does not show: something stands there on the floor, in front of it.

    The floor is the plane z = ``bounds[0, 2]``; its points under the volume
    (``bounds``' footprint grown by ``margin`` metres) are seen by most cameras of a ring,
    so a person who stood still all the take (in every plate) hides a different patch of
    floor from each view. A pixel is flagged when at least two other views, after their
    per-channel gain to this view (median over the shared floor), agree within
    ``agree_tol`` grey levels (RGB distance) and this plate is more than ``differ_tol``
    from their mean. Unlike ``plate_anomaly`` this needs no rare colour: a white shirt
    before white tiles is flagged too. Connected regions under ``min_px`` pixels are
    dropped (tile edges a pixel off). A view whose plate agrees with the others' floor
    on fewer than ``min_agree`` of those pixels has no shared floor (a 2D backdrop
    behind the people, a floor that is not the plane): nothing is flagged there (a
    tiled room's views agree on 0.85-0.89, the studio's painted backdrop on 0.50-0.59)."""
    b = np.asarray(bounds, dtype=np.float64)
    floor_z = float(b[0, 2])
    lo, hi = b[0, :2] - margin, b[1, :2] + margin
    n = len(cams)
    plates = [np.asarray(sm, dtype=np.float32) for sm in smalls]
    out = []
    for v in range(n):
        h, w = plates[v].shape[:2]
        flag = np.zeros((h, w), dtype=bool)
        rr, cc = np.mgrid[0:h, 0:w]
        rr, cc = rr.ravel(), cc.ravel()
        cam = cams[v]
        px = np.stack([cc * cam.width / w, rr * cam.height / h], axis=1).astype(np.float64)
        pts, hit = _floor_points(cam, px, floor_z)
        hit &= np.all((pts[:, :2] >= lo) & (pts[:, :2] <= hi), axis=1)
        sel = np.nonzero(hit)[0]
        if sel.size == 0 or n < 3:
            out.append(flag)
            continue
        pts, own = pts[sel], plates[v].reshape(-1, 3)[sel]
        vals = []
        for u in range(n):
            if u == v:
                continue
            val, ok, _, _ = _plate_colours(cams[u], plates[u], pts, working=True)
            if ok.sum() < 50:
                continue
            val = val * np.median((own[ok] + 1.0) / (val[ok] + 1.0), axis=0)
            vals.append(np.where(ok[:, None], val, np.nan))
        if len(vals) < 2:
            out.append(flag)
            continue
        c = np.stack(vals)  # [U,M,3]
        with np.errstate(invalid="ignore"):
            # one view against all at a time: [U,M,3] temporaries, not [U,U,M,3] (about
            # 200 MB at 15 views of 320x240); the same differences and norms
            agree = np.stack([np.linalg.norm(ci[None] - c, axis=2) <= agree_tol
                              for ci in c])  # [U,U,M]
        support = agree.sum(axis=1)  # [U,M], a view agrees with itself when it sees X
        best = np.argmax(support, axis=0)
        members = agree[best, :, np.arange(len(sel))].T  # [U,M]
        enough = support[best, np.arange(len(sel))] >= 2
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(np.where(members[..., None], c, np.nan), axis=0)
        differ = enough & (np.linalg.norm(own - mean, axis=1) > differ_tol)
        if np.mean(np.linalg.norm(own - mean, axis=1)[enough] <= agree_tol) < min_agree:
            out.append(flag)  # no floor plane the views share: a backdrop, not a room
            continue
        flag.reshape(-1)[sel[differ]] = True
        n_lab, lab, stats, _ = cv2.connectedComponentsWithStats(flag.astype(np.uint8), 8)
        keep = stats[:, cv2.CC_STAT_AREA] >= min_px
        keep[0] = False
        out.append(keep[lab])
    return out


def remove_static(stacks: Sequence[np.ndarray], ests: list[PlateEstimate], cams: Sequence,
                  bounds: np.ndarray, voxel: float = 0.05, misses: int = 1,
                  work_size: int = 320, chroma_threshold: float = 14.0,
                  brightness_threshold: float = 25.0, shadow_min: float = 0.4,
                  bright_max: float = 1.25, noise_sigmas: float = 3.0,
                  dilate_px: int = 2, grow_px: int = 8, dim_max: float | None = 0.8,
                  shadow_ncc: float = 0.6, floor: bool = True, min_top: float = 0.5,
                  columns: tuple[float, float, float] | None = None,
                  caps: tuple[float, float, float, float] | None = None
                  ) -> list[PlateEstimate]:
    """Plates without the static objects in the capture volume (a person who never
    moved: the take never showed the background behind him).

    Per view, the plate's colours that are rare beyond the volume's image
    (``plate_anomaly``) and, with ``floor``, its pixels that are not the floor the other
    views agree on behind them (``floor_anomaly``); the visual hull of those over all
    views (``hull_masks``, one view allowed to miss) is a static object inside the
    volume, seen by every camera (clutter beyond the volume, or a person-like
    distractor, is outside the hull; a component of it whose top stays under
    ``min_top`` metres is no person; with ``columns``, ``hull_masks``' columns above
    leg-only components: the upper body of a still person against a wall). With
    ``caps`` (``cap_grid``, ``_cap_anomalies``), also the pixels of the space just
    above each still person's top where the plate differs from the background inpainted
    over that space: a head that never moved, in front of a wall of its colours, is in
    every plate and the hull ends at his chin. In its image in each view, where the
    plate differs from the background inpainted from around it (``PlateTest``) or has a
    rare colour, the plate is replaced: by the median of the samples that look like that
    guess there (the background showed), else by the guess. ``stacks`` holds per view
    the samples [K,H,W,3] uint8."""
    smalls, anomalies = [], []
    for e, cam in zip(ests, cams, strict=True):
        h, w = work_shape(cam.height, cam.width, work_size)
        p = cv2.resize(e.plate, (w, h), interpolation=cv2.INTER_AREA)
        p = cv2.GaussianBlur(p, (3, 3), 0)
        inside = cv2.resize(box_view_mask(cam, bounds).astype(np.uint8), (w, h),
                            interpolation=cv2.INTER_NEAREST) > 0
        smalls.append(p)
        anomalies.append(plate_anomaly(p, inside))
    if floor:
        anomalies = [a | f for a, f in zip(anomalies, floor_anomaly(smalls, cams, bounds),
                                           strict=True)]

    def tests(e: PlateEstimate) -> dict:
        # a dark object before a light background is no shadow (dim_max, as the
        # plugin's test): the inpainted guess has no texture to show through it
        return dict(chroma_threshold=max(chroma_threshold, noise_sigmas * e.noise),
                    brightness_threshold=max(brightness_threshold, noise_sigmas * e.noise),
                    shadow_min=shadow_min, bright_max=bright_max,
                    dim_max=dim_max if dim_max and dim_max > shadow_min else None,
                    shadow_ncc=shadow_ncc)

    # a view whose samples mostly showed a person there (another one in front of the
    # static one) does not veto the hull; at least two views must see the rare colours
    loose = [(a | (e.covered > 0.5))[None] for a, e in zip(anomalies, ests, strict=True)]
    if caps is not None:
        extra = _cap_anomalies(cams, ests, smalls, anomalies, loose, bounds, voxel, misses,
                               caps, tests)
        anomalies = [a | c for a, c in zip(anomalies, extra, strict=True)]
        loose = [lo | c[None] for lo, c in zip(loose, extra, strict=True)]
    if not any(a.any() for a in anomalies):
        return ests
    hulls = hull_masks(cams, loose, bounds, voxel=voxel, misses=misses, min_top=min_top,
                       columns=columns)
    two = hull_masks(cams, [a[None] for a in anomalies], bounds, voxel=voxel,
                     misses=max(0, len(cams) - 2), min_top=min_top, columns=columns)
    hulls = [h & t for h, t in zip(hulls, two, strict=True)]
    out = []
    for e, stack, p, a, hull in zip(ests, stacks, smalls, anomalies, hulls, strict=True):
        region = hull[0].astype(np.uint8)
        if not region.any():
            out.append(e)
            continue
        thr = tests(e)
        # the object: the rare or not-background-like parts of the plate near the hull's
        # image that touch it (the hull of a few views is not the object's outline), then
        # the background guessed from around the whole object
        guess = cv2.inpaint(p, cv2.dilate(region, _disc(2)), 5, cv2.INPAINT_TELEA)
        near = cv2.dilate(region, _disc(grow_px)) > 0
        cand = ((a | PlateTest(guess)(p, **thr)) & near).astype(np.uint8)
        cand = cv2.morphologyEx(cand, cv2.MORPH_CLOSE, _disc(2))
        n_lab, lab = cv2.connectedComponents(cand, connectivity=8)
        touch = np.zeros(n_lab, bool)
        touch[np.unique(lab[(region > 0) & (cand > 0)])] = True
        touch[0] = False
        static = touch[lab].astype(np.uint8)
        if static.any():
            guess = cv2.inpaint(p, cv2.dilate(static, _disc(2)), 5, cv2.INPAINT_TELEA)
        if not static.any():
            out.append(e)
            continue
        hh, ww = e.plate.shape[:2]
        full = cv2.resize(static, (ww, hh), interpolation=cv2.INTER_NEAREST)
        scale = ww / p.shape[1]
        full = cv2.dilate(full, _disc(max(1, round(dilate_px * scale)))) > 0
        x, y, bw, bh = cv2.boundingRect(full.astype(np.uint8))
        box = (slice(y, y + bh), slice(x, x + bw))
        gfull = cv2.resize(guess, (ww, hh), interpolation=cv2.INTER_LINEAR)[box]
        test = PlateTest(gfull)
        crop = stack[:, box[0], box[1]]
        # each sample's gain against the whole plate (the crop is mostly the object)
        whole = PlateTest(e.plate)
        gains = [whole.gain(smp) for smp in stack]
        valid = np.stack([~test(c.astype(np.float32) / gn, **thr)
                          for c, gn in zip(crop, gains, strict=True)]) & full[box][None]
        plate = e.plate.copy()
        med = _masked_median(crop, valid)
        region_box = full[box]
        seen = valid.any(axis=0)
        patch = plate[box]
        patch[region_box & seen] = med[region_box & seen]
        patch[region_box & ~seen] = gfull[region_box & ~seen]
        guessed = (np.zeros((hh, ww), bool) if e.guessed is None else e.guessed.copy())
        guessed[box] = np.where(region_box, ~seen, guessed[box])
        out.append(PlateEstimate(plate=plate, foreground=e.foreground, covered=e.covered,
                                 filled=float(guessed.mean()), noise=e.noise,
                                 guessed=guessed))
    return out


def floor_transfer(ests: list[PlateEstimate], cams: Sequence, floor_z: float,
                   ring_px: int = 6, tol: float = 20.0, min_ring: int = 50,
                   lone: bool = False) -> list[PlateEstimate]:
    """Guessed plate pixels (``PlateEstimate.guessed``) that show the floor, taken
    from the other views' plates through the floor plane z = ``floor_z`` (metres).

    Where a person stood all the take, the floor behind him is seen by other cameras.
    Per view, a guessed pixel's ray meets the floor at X; a view u whose plate is not a
    guess at X's pixel lends its colour, scaled by the per-channel gain between the two
    plates on a ring of ``ring_px`` known pixels around the guessed region (views whose
    transfer does not match the ring within ``tol`` grey levels, median RGB distance,
    are not used: the ring is no floor for them, or they see something else). A pixel
    takes the median of at least two agreeing views (within ``tol`` of that median);
    with ``lone``, a pixel that one of those views alone sees takes its colour (the
    floor behind a person who stood still is often in view of one other camera only,
    the others' rays to it pass through him too or leave their image); elsewhere (a
    wall, a backdrop) the guess stays."""
    n = len(ests)
    out = list(ests)
    plates = [e.plate.astype(np.float32) for e in ests]
    for v in range(n):
        e, cam = ests[v], cams[v]
        if e.guessed is None or not e.guessed.any():
            continue
        g8 = e.guessed.astype(np.uint8)
        ring = (cv2.dilate(g8, _disc(ring_px)) > 0) & ~e.guessed
        rr, cc = np.nonzero(e.guessed | ring)
        pts, hit = _floor_points(cam, np.stack([cc, rr], axis=1).astype(np.float64), floor_z)
        is_ring = ring[rr, cc]
        own = plates[v][rr, cc]
        cands = []
        for u in range(n):
            if u == v:
                continue
            val, ok, qy, qx = _plate_colours(cams[u], plates[u], pts, working=False)
            ok &= hit
            if ests[u].guessed is not None:
                ok &= ~ests[u].guessed[qy, qx]
            r = ok & is_ring
            if r.sum() < min_ring:
                continue
            gain = np.median((own[r] + 1.0) / (val[r] + 1.0), axis=0)
            val = val * gain
            if np.median(np.linalg.norm(val[r] - own[r], axis=1)) > tol:
                continue
            cands.append(np.where(ok[:, None], val, np.nan))
        if len(cands) < (1 if lone else 2):
            continue
        c = np.stack(cands)  # [U,M,3]
        with warnings.catch_warnings():  # a pixel no view sees: NaN, never agrees
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(c, axis=0)
        agree = np.linalg.norm(c - med[None], axis=2) <= tol  # nan -> False
        need = 2
        if lone:  # a pixel that one view alone sees takes that view's colour
            need = np.where(np.isfinite(c[..., 0]).sum(axis=0) == 1, 1, 2)
        good = (agree.sum(axis=0) >= need) & ~is_ring
        if not good.any():
            continue
        plate = e.plate.copy()
        plate[rr[good], cc[good]] = np.clip(np.round(med[good]), 0, 255).astype(np.uint8)
        guessed = e.guessed.copy()
        guessed[rr[good], cc[good]] = False
        out[v] = PlateEstimate(plate=plate, foreground=e.foreground, covered=e.covered,
                               filled=float(guessed.mean()), noise=e.noise, guessed=guessed)
    return out


def plate_sheet(plates: Sequence[np.ndarray], images: Sequence[np.ndarray],
                silhouettes: Sequence[np.ndarray], names: Sequence[str],
                tile_height: int = 360) -> np.ndarray:
    """[H,W,3] uint8 RGB preview: per camera a column with the plate above a frame whose
    silhouette is outlined (red) and tinted."""
    cols = []
    for plate, img, sil, name in zip(plates, images, silhouettes, names, strict=True):
        h, w = plate.shape[:2]
        s = tile_height / h
        size = (max(1, round(w * s)), tile_height)
        p = cv2.resize(plate, size, interpolation=cv2.INTER_AREA)
        f = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        m = cv2.resize(sil.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
        f = f.copy()
        f[m > 0] = (0.6 * f[m > 0] + 0.4 * np.array([255, 0, 0])).astype(np.uint8)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(f, contours, -1, (255, 0, 0), 2)
        label = f"{name}: {100 * sil.mean():.1f}%"
        for img_ in (p, f):
            cv2.putText(img_, label if img_ is f else f"{name} plate", (6, 20),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 0), 2, cv2.LINE_AA)
        cols.append(np.vstack([p, np.full((4, size[0], 3), 255, np.uint8), f]))
    hmax = max(c.shape[0] for c in cols)
    gap = np.full((hmax, 4, 3), 255, np.uint8)
    out = []
    for c in cols:
        out += [c, gap]
    return np.hstack(out[:-1])
