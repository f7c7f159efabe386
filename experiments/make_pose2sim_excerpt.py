"""Regenerate ``tests/data/pose2sim_excerpt/`` from the Pose2Sim demo recording.

The excerpt is a take in the folder dataset's layout, small enough for the repository:

    tests/data/pose2sim_excerpt/
      calibration/Calib.qca.txt     the Qualisys calibration, scaled to the reduced size
      images/camNN/<frame:06d>.jpg  FRAMES of the 100, every image reduced SCALE times
      dataset.toml                  name, fps, num_persons
      LICENSE, README.md            BSD-3-Clause, perfanalytics; what this is

The images are decoded as they are (cam01 and cam02 at 1080 columns, 8 fewer than their
calibration), so the excerpt keeps the size mismatch of the real videos (2 columns at
1/4 size) for the tests of ``framework.calibration.fit_to_image``.

Usage::

    python experiments/make_pose2sim_excerpt.py [--src /work/shared/data/pose2sim_single]
        [--out tests/data/pose2sim_excerpt] [--force]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from framework.qualisys import SUBPIXEL  # noqa: E402
from framework.toml_io import write_toml  # noqa: E402
from framework.video import VideoReader  # noqa: E402

FRAMES = (0, 19, 39, 59, 79, 99)
"""Frame numbers of the excerpt, spread over the 100-frame take."""
SCALE = 4
"""Every image is reduced this many times in width and height."""
JPEG_QUALITY = 90


def scale_pixel(x: float, s: float) -> float:
    """A pixel coordinate (0 = centre of the first pixel) after reducing the image s times."""
    return (x + 0.5) / s - 0.5


def scale_qca(src: Path, dst: Path, s: float) -> None:
    """Write the Qualisys calibration ``src`` for images reduced ``s`` times to ``dst``.

    Focal lengths divide by s; principal points and sensor / window coordinates follow
    :func:`scale_pixel` (pixel centres), in the file's units of 1/64 pixel where it uses
    them. Distortion (normalised coordinates) and the transform do not change.
    """
    tree = ET.parse(src)
    for cam in tree.getroot().findall("cameras/camera"):
        for tag in ("fov_marker", "fov_marker_max", "fov_video", "fov_video_max"):
            e = cam.find(tag)
            if e is None:
                continue
            for k in ("left", "top"):
                e.set(k, str(round(float(e.get(k)) / s)))
            for k in ("right", "bottom"):
                e.set(k, str(round((float(e.get(k)) + 1) / s) - 1))
        e = cam.find("intrinsic")
        for k in ("focalLengthU", "focalLengthV"):
            e.set(k, f"{float(e.get(k)) / s:.6f}")
        for k in ("centerPointU", "centerPointV", "sensorMaxU", "sensorMaxV"):
            e.set(k, f"{scale_pixel(float(e.get(k)) / SUBPIXEL, s) * SUBPIXEL:.6f}")
    dst.parent.mkdir(parents=True, exist_ok=True)
    tree.write(dst, encoding="ASCII", xml_declaration=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--src", default="/work/shared/data/pose2sim_single")
    p.add_argument("--out", default=str(ROOT / "tests" / "data" / "pose2sim_excerpt"))
    p.add_argument("--force", action="store_true", help="replace an existing excerpt")
    args = p.parse_args(argv)
    src, out = Path(args.src), Path(args.out)
    if out.exists():
        if not args.force:
            print(f"error: {out} exists; pass --force to replace it", file=sys.stderr)
            return 2
        shutil.rmtree(out)
    videos = sorted((src / "videos").glob("cam*.mp4"))
    for video in videos:
        folder = out / "images" / video.stem
        folder.mkdir(parents=True)
        with VideoReader(video) as reader:
            for f in FRAMES:
                rgb = reader[f]
                h, w = rgb.shape[:2]
                small = cv2.resize(rgb, (round(w / SCALE), round(h / SCALE)),
                                   interpolation=cv2.INTER_AREA)
                cv2.imwrite(str(folder / f"{f:06d}.jpg"), cv2.cvtColor(small, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    scale_qca(src / "calibration" / "Calib.qca.txt", out / "calibration" / "Calib.qca.txt",
              SCALE)
    write_toml({"name": "pose2sim_excerpt", "fps": 60.0, "num_persons": 1},
               out / "dataset.toml")
    shutil.copy(src / "LICENSE", out / "LICENSE")
    (out / "README.md").write_text(
        "# Excerpt of a real recording (Pose2Sim Demo_SinglePerson)\n\n"
        "Frames " + ", ".join(map(str, FRAMES)) + f" of the four 60 fps videos, reduced "
        f"{SCALE} times (JPEG quality {JPEG_QUALITY}),\nand the Qualisys calibration scaled "
        "to that size. From the demo that ships in the `pose2sim`\nwheel (0.10.49), "
        "BSD-3-Clause, copyright perfanalytics: see `LICENSE`.\n\n"
        "cam01 and cam02 are 2 columns narrower than their calibration (the original "
        "videos\nlost 8 columns to their encoder); the folder dataset reads them as "
        "cropped.\n\nRegenerate with `python experiments/make_pose2sim_excerpt.py "
        "--force`.\n")
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"wrote {out} ({len(videos)} cameras x {len(FRAMES)} frames, {size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
