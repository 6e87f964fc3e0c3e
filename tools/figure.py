"""The paper's Figure 2, bottom row, from a baked EXR: one PNG per map and the four maps
side by side.

    python tools/figure.py out/demo.exr out/
"""

import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIGURE_MAPS = ("normal", "geometric_normal", "geometric_displaced_normal", "displaced_normal")


def _files():
    sys.path.insert(0, ROOT)
    import core.io.files as files  # noqa: E402
    return files


def shrink(img, factor):
    if factor <= 1:
        return img
    h, w = img.shape[0] // factor * factor, img.shape[1] // factor * factor
    return img[:h, :w].reshape(h // factor, factor, w // factor, factor, -1).mean(axis=(1, 3))


def main(exr, folder, thumb=0):
    files = _files()
    layers = files.read_exr(exr)
    os.makedirs(folder, exist_ok=True)
    row = []
    for name in FIGURE_MAPS:
        if name not in layers:
            print(f"error: {exr} has no '{name}' layer (bake with --maps all)", file=sys.stderr)
            return 2
        rgb = layers[name][..., :3]
        files.write_png(os.path.join(folder, f"{name}.png"), rgb)
        row.append(rgb)
    gap = np.ones((row[0].shape[0], max(row[0].shape[1] // 64, 2), 3), dtype=np.float32)
    sheet = np.concatenate(sum(([m, gap] for m in row), [])[:-1], axis=1)
    files.write_png(os.path.join(folder, "maps.png"), sheet, bits=8, small=True)
    print(f"wrote {len(row)} maps and maps.png into {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
