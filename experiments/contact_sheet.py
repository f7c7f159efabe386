"""Contact sheet: one touching frame of synthetic_handshake, all 8 views tiled (4 x 2),
at half resolution.

Run: python experiments/contact_sheet.py  -> experiments/results/contact_sheet_handshake.png
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from plugins.dataset.synthetic import synthetic_handshake


def main() -> None:
    ds = synthetic_handshake()
    frame = next(i for i in range(len(ds)) if ds.touching(i))
    images = ds[frame].images
    rows = [np.concatenate(list(images[r * 4:(r + 1) * 4]), axis=1) for r in range(2)]
    sheet = np.concatenate(rows, axis=0)
    # half size keeps the committed PNG small (the noise texture does not compress)
    sheet = cv2.resize(sheet, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    out = Path(__file__).parent / "results" / "contact_sheet_handshake.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    print(f"frame {frame} (touching) -> {out}")


if __name__ == "__main__":
    main()
