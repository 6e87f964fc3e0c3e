"""The accuracy table of docs/accuracy.md: both methods against the nearest-point reference of
``tests/analytic.py`` (the displaced smooth surface as each mesh's UVs map onto it) on a unit
sphere, a torus and an ellipsoid at three tessellations, for a height and a normal-dependent
offset.

    .venv/bin/python tools/accuracy.py [--size 1024] [--every 1] [--differenced]

Prints Markdown: mean and 99th percentile of the angle between each method's object-space
displaced normal map and the exact normal, in degrees, and the smooth method's share of the
paper method's error. With ``--differenced``, the smooth method's table for sources without
derivatives (docs/accuracy.md, "one evaluation per texel"): the coarse and fine meshes, each
displacement as the expression (exact derivatives) and as a function that gives values only
(as a node group does), differenced on the stencil and between neighbours, with the
evaluations per covered texel of the latter.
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
    parser.add_argument("--differenced", action="store_true",
                        help="the table of sources without derivatives (stencil against neighbours)")
    args = parser.parse_args(argv)
    import numpy as np
    analytic = _load()
    if args.differenced:
        return differenced(analytic, args.size, args.every)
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


def differenced(analytic, size, every):
    """The smooth method's errors for a source without derivatives (see the module docstring)."""
    import numpy as np

    from displaced_normals.core import smooth
    from displaced_normals.core.displacement import PointFunction
    from displaced_normals.core.expression import compile_expression
    from displaced_normals.core.pipeline import BakeSettings, bake

    from helpers import angle_deg, decode_colours

    class Counted(PointFunction):
        points = 0

        def __call__(self, points):
            Counted.points += len(points)
            return super().__call__(points)
    print("| surface | triangles | displacement | exact derivatives | stencil (before) | neighbours (now) | "
          "evaluations per texel |")
    print("|---|---:|---|---:|---:|---:|---:|")
    for surface, tessellations in TESSELLATIONS.items():
        mesh, nearest = analytic.COMPARISON_SURFACES[surface]
        for segments in (tessellations[0], tessellations[-1]):
            soup = mesh(*segments)
            for case, text in analytic.COMPARISON_CASES.items():
                expression = compile_expression(text)
                covered, ref = analytic.nearest_point_reference(soup, nearest, expression.evaluate, size, size,
                                                                every=every)
                mask = covered & np.isfinite(ref).all(axis=-1)
                if surface in analytic.POLED:
                    v = (np.arange(size) + 0.5) / size
                    mask &= ((v > 1 / segments[1]) & (v < 1 - 1 / segments[1]))[:, None]
                settings = BakeSettings(width=size, height=size, space="OBJECT", margin=0)
                cells = []
                for neighbours in (None, 0, smooth.NEIGHBOURS):
                    source = expression
                    if neighbours is not None:
                        smooth.NEIGHBOURS, source = neighbours, Counted(
                            lambda P, N, u, v, e=expression: e.evaluate(P, N, u, v), precision="float32")
                    Counted.points = 0
                    result = bake(soup, source, settings)
                    err = angle_deg(decode_colours(result.maps["displaced_normal"]), ref)[mask]
                    cells.append(f"{err.mean():.4f} / {np.percentile(err, 99):.4f}")
                per_texel = Counted.points / int(result.coverage.sum())
                print(f"| {surface} | {len(soup):,} | {case} | " + " | ".join(cells) + f" | {per_texel:.2f} |",
                      flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
