"""The figure of docs/files.md's maps: the paper's example (the demo sphere and its displacement)
baked by the defaults (the smooth method, tangent space) with the displaced normal, height,
displacement and curvature maps, side by side as 8-bit colours.

    .venv/bin/python tools/maps_figure.py OUT.png [--size 256]

Height and displacement are shown as their PNG files encode them (``0.5 + value / (2 range)``);
the curvature on a diverging scale (blue where the surface is hollow, white 0, red where it
bulges), clipped at its 90th percentile magnitude (detail finer than the texels has curvatures
far larger than the rest: a wider scale would show only those).
"""

import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from render_figure import run_registered  # noqa: E402

MAPS = ("displaced_normal", "height", "displacement", "curvature")
GAP = 8


def colours(result):
    """(h, w, 3) float colours in [0, 1] of each map."""
    from displaced_normals.core.io.files import encode_values, value_range
    out = [result.maps["displaced_normal"]]
    for name in ("height", "displacement"):
        values = result.maps[name]
        rgb = encode_values(values, value_range(values))
        out.append(np.repeat(rgb, 3, axis=2) if rgb.shape[2] == 1 else rgb)
    curvature = result.maps["curvature"][..., 0].astype(np.float64)
    scale = max(float(np.percentile(np.abs(curvature[result.coverage]), 90)), 1e-9)
    t = np.clip(curvature / scale, -1.0, 1.0)[..., None]
    red, white, blue = np.array([0.8, 0.1, 0.1]), np.ones(3), np.array([0.1, 0.25, 0.85])
    out.append(np.where(t > 0, white + t * (red - white), white - t * (blue - white)))
    return out


def _run(bpy, args, t_start):
    from displaced_normals.core.expression import PAPER_EXPRESSION
    from displaced_normals.core.io.files import write_png
    from displaced_normals.operators.bridge import demo
    from displaced_normals.operators.bridge.job import Job, bake_object
    obj = demo.build_demo_object(bpy.context)
    outcome = bake_object(obj, bpy.context.evaluated_depsgraph_get(),
                          Job(expression=PAPER_EXPRESSION, width=args.size, height=args.size, maps=MAPS, images=False))
    pieces = colours(outcome.result)
    size = args.size
    sheet = np.ones((size, len(pieces) * size + (len(pieces) - 1) * GAP, 3))
    for i, piece in enumerate(pieces):
        sheet[:, i * (size + GAP):i * (size + GAP) + size] = piece
    write_png(args.output, sheet, bits=8, small=True)
    print(f"wrote {args.output}")
    return 0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("output")
    p.add_argument("--size", type=int, default=256)
    return run_registered(_run, p.parse_args(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    sys.exit(main())
