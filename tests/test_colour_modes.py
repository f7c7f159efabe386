"""Which colours ``learn_colours`` calls skin, from region colour counts alone (no
rendering): skin is what head and hands share *and* the hand region holds more of than
the rest of the body; hair (head only) and clothing of the hair's colour (grey hair, grey
sleeves and shirt) are not skin; bare arms still are."""

from __future__ import annotations

import numpy as np

from plugins.blobs.learn_colours import (
    BINS,
    FEET,
    HAND,
    HEAD,
    OTHER,
    LearnConfig,
    classes_from_counts,
    lab_index,
)

SKIN, GREY, HAIR, TROUSERS, SHOE = (220, 170, 130), (120, 120, 125), (80, 50, 30), (
    40, 70, 160), (40, 170, 60)


def _counts(pixels: dict[int, list[tuple[tuple[int, int, int], int]]]) -> np.ndarray:
    """[1,4,nb] counts of one person: region -> [(RGB, pixels)], each colour spread over
    a few shades (0.8..1.1) and a little noise, as a camera sees it."""
    rng = np.random.default_rng(0)
    nb = int(np.prod(BINS))
    H = np.zeros((1, 4, nb))
    for region, items in pixels.items():
        for rgb, n in items:
            shade = rng.uniform(0.8, 1.1, (n, 1))
            px = np.clip(np.array(rgb) * shade + rng.normal(0, 2, (n, 3)), 0, 255)
            H[0, region] += np.bincount(lab_index(px.astype(np.uint8)[None])[0], minlength=nb)
    return H


def _share(model, kind: str, rgb) -> float:
    """Share of the shaded pixels of colour ``rgb`` that the model puts in ``kind``."""
    px = np.clip(np.array(rgb) * np.linspace(0.85, 1.05, 50)[:, None], 0, 255).astype(np.uint8)
    return float((model.classify(px[None])[kind] > 0).mean())


def test_grey_hair_and_grey_shirt_are_not_skin() -> None:
    H = _counts({HEAD: [(SKIN, 3000), (GREY, 2500)],
                 HAND: [(SKIN, 1500), (GREY, 1500), (TROUSERS, 2000)],
                 OTHER: [(GREY, 25000), (TROUSERS, 20000)],
                 FEET: [(SHOE, 3000), (TROUSERS, 500)]})
    model = classes_from_counts(H, np.zeros(H.shape[2]), LearnConfig())
    assert _share(model, "skin", SKIN) > 0.8
    assert _share(model, "skin", GREY) == 0.0
    assert _share(model, "skin", TROUSERS) == 0.0
    assert _share(model, "shoe", SHOE) > 0.8
    assert not model.bare_skin


def test_hair_is_not_skin_and_bare_arms_are_bare_skin() -> None:
    H = _counts({HEAD: [(SKIN, 3000), (HAIR, 2500)],
                 HAND: [(SKIN, 3000), (TROUSERS, 2000)],  # hands and bare forearms
                 OTHER: [(SKIN, 8000), (GREY, 15000), (TROUSERS, 20000)],
                 FEET: [(SHOE, 3000), (TROUSERS, 500)]})
    model = classes_from_counts(H, np.zeros(H.shape[2]), LearnConfig())
    assert _share(model, "skin", SKIN) > 0.8
    assert _share(model, "skin", HAIR) == 0.0
    assert _share(model, "skin", GREY) == 0.0
    assert model.bare_skin and model.meta["position_rules"]
