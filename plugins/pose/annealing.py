"""Weights and resampling of the annealed particle filter's rounds, and its robust cost.

Speed: the ``systematic`` resampler is filterpy's algorithm vectorised, with the same
indices as filterpy's loop for the same seed (tests/test_pose.py).
"""

from __future__ import annotations

import numpy as np


def resample(weights: np.ndarray, method: str, rng: np.random.Generator,
             legacy: np.random.RandomState | None = None) -> np.ndarray:
    """Indices [N] drawn by filterpy's resamplers, seeded from ``rng``.

    filterpy draws from numpy's global RandomState; it is seeded from ``rng`` for the call
    and restored afterwards, so runs are deterministic and nobody else's stream changes.
    ``systematic_np`` is a vectorised systematic resampler (same algorithm, no Python loop).
    ``legacy``: the RandomState of the ``systematic`` offset (``systematic_offset``).
    """
    from filterpy import monte_carlo

    w = np.asarray(weights, dtype=float)
    w = w / w.sum()
    n = len(w)
    if method == "systematic_np":
        pos = (rng.random() + np.arange(n)) / n
        return np.minimum(np.searchsorted(np.cumsum(w), pos, side="right"), n - 1)
    if method == "systematic":
        # filterpy's systematic_resample, vectorised: the same offset (the first double of
        # a legacy RandomState seeded like np.random.seed) and the same rule ("first j
        # with position < cumsum[j]" = searchsorted right), so the same indices, without
        # the Python loop and the get/set of the global state (most of the call's time)
        pos = (systematic_offset(rng, legacy) + np.arange(n)) / n
        return np.minimum(np.searchsorted(np.cumsum(w), pos, side="right"), n - 1)
    fn = RESAMPLERS[method]
    state = np.random.get_state()
    np.random.seed(int(rng.integers(2**32 - 1)))
    try:
        idx = getattr(monte_carlo, fn)(w)
    finally:
        np.random.set_state(state)
    return np.minimum(np.asarray(idx, dtype=np.int64), n - 1)


def systematic_offset(rng: np.random.Generator,
                      legacy: np.random.RandomState | None = None) -> float:
    """The systematic resampler's offset in [0, 1): filterpy's (the first double of a legacy
    RandomState seeded from ``rng``). ``legacy``: the RandomState to reseed (default a
    module-wide one; a thread needs its own)."""
    legacy = _LEGACY if legacy is None else legacy
    legacy.seed(int(rng.integers(2**32 - 1)))
    return float(legacy.random_sample())


_LEGACY = np.random.RandomState(0)  # private stream for the systematic offset
RESAMPLERS = {"systematic": "systematic_resample", "stratified": "stratified_resample",
              "residual": "residual_resample", "multinomial": "multinomial_resample"}


def huber(x: np.ndarray, k: float) -> np.ndarray:
    """x^2 for |x| <= k, else k^2 + 2k(|x| - k) (continuous slope): robust squared error.

    Elementwise: the shape and units (squared) of ``x``.
    """
    a = np.abs(x)
    return np.where(a <= k, a * a, k * k + 2.0 * k * (a - k))


_BETAS = np.logspace(-3, 3, 61)


def annealing_weights(cost: np.ndarray, survival: float) -> np.ndarray:
    """Weights [N] (summing to 1) exp(-beta * cost) of costs [N], with beta chosen so that
    ESS / N_valid ~= ``survival``.

    The adaptive exponent (Deutscher's annealed particle filter) makes the filter
    independent of the cost's scale. Infinite cost (a broken constraint) -> weight 0.
    """
    ok = np.isfinite(cost)
    w = np.zeros(len(cost))
    if not ok.any():
        return np.full(len(cost), 1.0 / len(cost))
    c = cost[ok] - cost[ok].min()
    s = c / max(float(c.std()), 1e-12)
    n_ok = ok.sum()
    # all candidate exponents at once (log grid on the standardised cost), no bisection loop
    betas = _BETAS[:, None]
    e = np.exp(-betas * s[None])
    ess = e.sum(axis=1) ** 2 / np.maximum((e * e).sum(axis=1), 1e-300)
    good = np.flatnonzero(ess / n_ok >= survival)
    beta = float(_BETAS[good[-1]]) if good.size else float(_BETAS[0])
    w[ok] = np.exp(-beta * s)
    return w / w.sum()
