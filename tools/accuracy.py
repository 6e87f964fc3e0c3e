"""The accuracy table of docs/accuracy.md: both methods against the nearest-point reference of
``tests/analytic.py`` (the displaced smooth surface as each mesh's UVs map onto it) on a unit
sphere, a torus and an ellipsoid at three tessellations, for a height and a normal-dependent
offset.

    .venv/bin/python tools/accuracy.py [--size 1024] [--every 1]

Prints Markdown: mean and 99th percentile of the angle between each method's object-space
displaced normal map and the exact normal, in degrees, and the smooth method's share of the
paper method's error.
"""

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# 768, 3,072 and 12,000 triangles
TESSELLATIONS = {"sphere": ((32, 12), (64, 24), (100, 60)), "torus": ((24, 16), (48, 32), (100, 60)),
                 "ellipsoid": ((32, 12), (64, 24), (100, 60))}


def _load():
    sys.path.insert(0, ROOT)
    sys.path.insert(0, os.path.join(ROOT, "tests"))
    import bake  # noqa: E402  (the repository's bake.py loads this folder as 'displaced_normals')
    bake.load_package()
    import analytic  # noqa: E402
    return analytic


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1024, help="map size in texels (default 1024)")
    parser.add_argument("--every", type=int, default=1, help="sample every n-th texel in x and y (default 1)")
    args = parser.parse_args(argv)
    import numpy as np
    analytic = _load()
    print("| surface | triangles | displacement | paper mean | paper p99 | smooth mean | smooth p99 | "
          "smooth / paper (mean, p99) |")
    print("|---|---:|---|---:|---:|---:|---:|---:|")
    for surface, tessellations in TESSELLATIONS.items():
        for segments in tessellations:
            for case in analytic.COMPARISON_CASES:
                triangles, errors = analytic.method_errors(surface, segments, case, args.size, every=args.every)
                (pm, pp), (sm, sp) = [(e.mean(), np.percentile(e, 99)) for e in (errors["PAPER"], errors["SMOOTH"])]
                print(f"| {surface} | {triangles:,} | {case} | {pm:.3f} | {pp:.3f} | {sm:.3f} | {sp:.3f} | "
                      f"{sm / pm:.2f}, {sp / pp:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
