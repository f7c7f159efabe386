"""The seeded draw of the varied studio (``dataset=synthetic_varied dataset.variation=N``).

Helper module of the synthetic dataset plugins (no hooks). ``draw(N)`` returns concrete
values for every appearance and capture parameter of ``SyntheticStudio`` (the named
parameters every studio dataset takes, see ``synthetic._studio_rig``) plus the motion;
the ``synthetic_varied`` factory uses them wherever the config leaves a parameter
``null``. Same N, same values, on every machine (numpy's PCG64 seeded by [N, 16]).

What varies (ranges are the draw's, every parameter can be set outside them):

- motion: handshake, shoulder touch, kick (person heights 1.55-1.92 m) or the CMU
  handshake;
- people: skin tone per person uniform over the whole ramp (0 very light .. 1 very
  dark), shoes (black, white, skin-like, grey, brown, red, blue, tan, the studio green),
  shirts and trousers from a wide palette (a skin-coloured top one time in six), stripes
  or checks, bare arms (1 in 5) or a bare torso (1 in 10), hair;
- lighting: gain 0.6-1.3, a colour cast of a few per cent, per-camera exposure and white
  balance spreads, slow flicker (up to 8 %, 20-80 frame period);
- background: a textured 3D room (3 in 5) or the studio's 2D texture, 2-9 static clutter
  objects (mostly skin-coloured), a person-like distractor beyond the cameras (7 in 10);
  never a clean plate, people in view from the first frame (every motion starts with
  them standing in the capture volume);
- rig: 6-16 cameras, mixed heights and distances (4 in 5) or a ring at one height, image
  sizes from 640x480 to 1920x1080, lens distortion (3 in 4).
"""

from __future__ import annotations

import numpy as np

from plugins.dataset.studio_render import skin_rgb

MOTIONS = ("handshake", "shoulder_touch", "kick", "cmu_handshake")
"""Motions of the varied studio: the three scripted sequences and the CMU handshake."""
SIZES = ((640, 480), (800, 600), (1024, 768), (1280, 720), (1280, 960), (1920, 1080))
"""Image sizes (width, height) of the draw."""
SHOES: dict[str, tuple[int, int, int] | None] = {
    "black": (25, 25, 28), "white": (235, 235, 230), "skin": None, "grey": (120, 120, 125),
    "brown": (100, 65, 40), "red": (180, 40, 40), "blue": (40, 60, 150),
    "tan": (190, 150, 100), "green": (40, 170, 60)}
"""Shoe colours (``skin``: a skin tone)."""
CLOTHES: tuple[tuple[int, int, int], ...] = (
    (200, 40, 40), (230, 120, 40), (230, 200, 60), (240, 240, 235), (25, 25, 30),
    (120, 120, 125), (40, 70, 160), (90, 60, 160), (30, 40, 90), (60, 140, 70),
    (230, 150, 170), (200, 180, 140), (110, 70, 45), (75, 78, 88), (60, 150, 160))
"""Shirt and trouser colours (red, orange, yellow, white, black, grey, blues, purple,
green, pink, beige, brown, teal)."""
HAIR: tuple[tuple[int, int, int], ...] = (
    (35, 32, 35), (80, 50, 30), (200, 170, 100), (150, 150, 150), (150, 70, 30))


def _pick(rng: np.random.Generator, seq):
    return seq[int(rng.integers(len(seq)))]


def _rgb(c) -> list[float]:
    return [round(float(v), 1) for v in c]


def random_look(rng: np.random.Generator, person: int) -> dict:
    """A random appearance dict (``studio_render.APPEARANCE_KEYS``) of one person,
    skin included (tone uniform on the ramp)."""
    tone = float(rng.uniform(0.0, 1.0))
    look: dict = {"skin": _rgb(skin_rgb(tone))}
    shoe = _pick(rng, list(SHOES))
    look["shoe"] = _rgb(skin_rgb(float(rng.uniform(0.1, 0.9))) if SHOES[shoe] is None
                        else SHOES[shoe])
    look["shirt"] = _rgb(skin_rgb(float(rng.uniform(0.0, 1.0))) if rng.uniform() < 1 / 6
                         else _pick(rng, CLOTHES))
    look["trousers"] = _rgb(_pick(rng, CLOTHES))
    look["hair"] = _rgb(_pick(rng, HAIR))
    u = rng.uniform()
    look["shirt_pattern"] = "none" if u < 0.6 else ("stripes" if u < 0.8 else "checks")
    u = rng.uniform()
    look["trousers_pattern"] = "none" if u < 0.8 else ("stripes" if u < 0.9 else "checks")
    look["pattern_rgb"] = _rgb(_pick(rng, CLOTHES))
    look["pattern_period"] = round(float(rng.uniform(0.05, 0.14)), 3)
    u = rng.uniform()
    look["bare_arms"] = bool(u < 0.2)
    look["bare_torso"] = bool(u < 0.1)
    return look


def draw(variation: int) -> dict:
    """Every parameter of variation ``variation`` (a plain dict of YAML-able values):
    motion, heights, rig, image, appearance (with the skin tones), lighting, background.
    Deterministic in ``variation``."""
    v = int(variation)
    if v < 0:
        raise ValueError(f"variation must be >= 0, got {variation!r}")
    rng = np.random.default_rng([v, 16])
    motion = _pick(rng, MOTIONS)
    heights = [round(float(h), 3) for h in rng.uniform(1.55, 1.92, 2)]
    width, height = _pick(rng, SIZES)
    layout = "mixed" if rng.uniform() < 0.8 else "ring"
    if rng.uniform() < 0.75:
        distortion = [round(float(rng.uniform(-0.3, 0.05)), 4),
                      round(float(rng.uniform(-0.05, 0.1)), 4),
                      round(float(rng.uniform(-0.002, 0.002)), 5),
                      round(float(rng.uniform(-0.002, 0.002)), 5), 0.0]
    else:
        distortion = [0.0, 0.0, 0.0, 0.0, 0.0]
    looks = [random_look(rng, p) for p in range(2)]
    out = {
        "variation": v,
        "motion": motion,
        "heights": heights,
        "num_cameras": int(rng.integers(6, 17)),
        "layout": layout,
        "radius": round(float(rng.uniform(3.5, 5.5)), 3),
        "camera_height": round(float(rng.uniform(1.2, 3.0)), 3),
        "width": int(width),
        "height": int(height),
        "distortion": distortion,
        "noise_std": round(float(rng.uniform(1.0, 4.0)), 2),
        "appearance": looks,
        "light_gain": round(float(rng.uniform(0.6, 1.3)), 3),
        "light_cast": [round(float(c), 3) for c in np.exp(rng.normal(0.0, 0.06, 3))],
        "exposure_spread": round(float(rng.uniform(0.0, 0.2)), 3),
        "white_balance_spread": round(float(rng.uniform(0.0, 0.06)), 3),
        "flicker": round(float(rng.uniform(0.0, 0.08)), 3),
        "flicker_period": round(float(rng.uniform(20.0, 80.0)), 1),
        "backdrop": "room" if rng.uniform() < 0.6 else "plate",
        "clutter": int(rng.integers(2, 10)),
        "distractor": bool(rng.uniform() < 0.7),
        "plate": False,
        "scene_seed": v,
    }
    return out


def describe(params: dict) -> str:
    """One line naming a variation's main parameters (for tables and contact sheets)."""
    looks = params.get("appearance") or []
    skins = "/".join(f"{int(np.mean(lk['skin']))}" for lk in looks if "skin" in lk)
    extras = []
    for lk in looks:
        if lk.get("bare_torso"):
            extras.append("bare torso")
        elif lk.get("bare_arms"):
            extras.append("bare arms")
        if lk.get("shirt_pattern", "none") != "none":
            extras.append(lk["shirt_pattern"])
    return (f"{params['motion']}, {params['num_cameras']} cams {params['layout']}, "
            f"{params['width']}x{params['height']}, k1={params['distortion'][0]:+.2f}, "
            f"skin {skins}, gain {params['light_gain']:.2f}, {params['backdrop']}, "
            f"clutter {params['clutter']}{', distractor' if params['distractor'] else ''}"
            + (f", {', '.join(extras)}" if extras else ""))
