"""Bake displaced normals without the user interface.

    blender -b scene.blend --python-exit-code 1 -P bake.py -- [options]
    python bake.py -- [options]            (with the bpy module installed)

Exit status: 0 on success, 2 (with one line "error: ..." on stderr) for bad input,
1 for an internal failure. Settings not given on the command line come from the scene's
Displaced Normals panel settings (or their defaults).
"""

import argparse
import atexit
import importlib.util
import os
import sys
import traceback

_HERE = os.path.dirname(os.path.abspath(__file__))
_PACKAGE = "displaced_normals"


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(message)


def _parser():
    p = _Parser(prog="bake.py", description="Bake displaced normal maps in texture space.",
                epilog="Options go after '--': blender -b file.blend -P bake.py -- --output out.exr")
    p.add_argument("--blend", metavar="FILE", help="open this .blend file first")
    p.add_argument("--object", metavar="NAME", help="object to bake (default: the active object)")
    p.add_argument("--demo", action="store_true",
                   help="bake the paper's example: a 38,016-triangle sphere with its displacement, 1024x1024")
    p.add_argument("--expr", metavar="EXPR", help="displacement expression (height, or 'x, y, z' offset)")
    p.add_argument("--node-group", metavar="NAME", help="Geometry Nodes group giving Height or Offset")
    p.add_argument("--scale", metavar="S", help="displacement scale factor")
    p.add_argument("--size", metavar="N|WxH", help="map size in texels, e.g. 2048 or 2048x1024")
    p.add_argument("--uv-map", metavar="NAME", help="UV map (default: the active render UV map)")
    p.add_argument("--space", choices=("tangent", "object"), help="normal space (default tangent)")
    p.add_argument("--green", choices=("opengl", "directx"), help="green channel convention (default opengl)")
    p.add_argument("--margin", metavar="N", help="margin in texels (default 16)")
    p.add_argument("--blur", metavar="R", help="paper method: blur radius of the undisplaced positions, texels "
                   "(default 0)")
    p.add_argument("--method", choices=("smooth", "paper"),
                   help="smooth (default): the smooth surface the normals describe, exact derivatives; "
                        "paper: the paper's method, as baked before")
    p.add_argument("--maps", choices=("displaced", "all"), help="bake only the displaced normal map, or all maps")
    p.add_argument("--output", metavar="PATH", help=".exr (every map as a layer) or .png (16-bit displaced normal)")
    p.add_argument("--half", action="store_true", help="EXR layers as 16-bit half floats (default 32-bit)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def _number(text, name, kind):
    try:
        return kind(text)
    except ValueError:
        raise UsageError(f"--{name} must be a {'whole number' if kind is int else 'number'}, got '{text}'") from None


def parse_size(text):
    """'N' or 'WxH' -> (w, h)."""
    parts = text.lower().split("x")
    # isdecimal, not isdigit: int() refuses digits such as '²' that isdigit accepts
    if len(parts) not in (1, 2) or not all(p.strip().lstrip("-").isdecimal() for p in parts):
        raise UsageError(f"--size must be N or WxH (like 2048 or 2048x1024), got '{text}'")
    values = [int(p) for p in parts]
    return (values[0], values[0]) if len(values) == 1 else (values[0], values[1])


def parse(argv):
    # an expression may start with a minus ("-0.02*sin(u)"), which argparse takes for an option
    argv = list(argv)
    for i in range(len(argv) - 1):
        if argv[i] == "--expr":
            argv[i:i + 2] = [f"--expr={argv[i + 1]}"]
            break
    args = _parser().parse_args(argv)
    for name, what in (("blend", "a .blend file"), ("object", "an object name"), ("output", "an .exr or .png file")):
        if getattr(args, name) == "":
            raise UsageError(f"--{name} needs {what}, got ''")
    if args.expr is not None and args.node_group is not None:
        raise UsageError("give --expr or --node-group, not both")
    if args.half and not (args.output or "").lower().endswith(".exr"):
        raise UsageError("--half applies to .exr output: give --output FILE.exr")
    if args.size is not None:
        args.size = parse_size(args.size)
    if args.scale is not None:
        args.scale = _number(args.scale, "scale", float)
    for name in ("margin", "blur"):
        if getattr(args, name) is not None:
            setattr(args, name, _number(getattr(args, name), name, int))
    return args


def load_package():
    """This folder as the package 'displaced_normals' (whatever the folder is called)."""
    if _PACKAGE in sys.modules:
        return sys.modules[_PACKAGE]
    spec = importlib.util.spec_from_file_location(_PACKAGE, os.path.join(_HERE, "__init__.py"),
                                                  submodule_search_locations=[_HERE])
    module = importlib.util.module_from_spec(spec)
    sys.modules[_PACKAGE] = module
    spec.loader.exec_module(module)
    return module


def _argv():
    argv = sys.argv
    return argv[argv.index("--") + 1:] if "--" in argv else argv[1:]


def _one_line(message):
    """Messages quote names and paths as given, which may hold line breaks: keep one line."""
    return str(message).replace("\r", "\\r").replace("\n", "\\n")


def main(argv=None):
    try:
        args = parse(_argv() if argv is None else argv)
    except UsageError as exc:
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 2
    try:
        import bpy
    except ImportError:
        print("error: bake.py runs inside Blender (blender -b -P bake.py -- ...) or with the bpy module",
              file=sys.stderr)
        return 2
    try:
        return _bake(bpy, args)
    except BrokenPipeError:
        return 1  # the reader of our output went away (bake.py ... | head): nothing to report
    except Exception:
        traceback.print_exc()
        print("error: internal failure (the traceback above is a bug; please report it)", file=sys.stderr)
        return 1


def _refuse(message):
    print(f"error: {_one_line(message)}", file=sys.stderr)
    return 2


def _bake(bpy, args):
    """The bake of the command line; returns the exit status."""
    package = load_package()
    from displaced_normals.core.errors import BakeError
    from displaced_normals.core.progress import ProgressPrinter
    from displaced_normals.operators.bridge.job import Job, bake_object
    try:
        _open_blend(bpy, args.blend)
        if not hasattr(bpy.types.Scene, "displaced_normals"):
            package.register()
            # the bpy module of Blender 4.2 and 4.5 crashes at exit with classes still registered
            atexit.register(package.unregister)
        context = bpy.context
        job = Job.from_settings(context.scene.displaced_normals)
        obj = _target_object(bpy, args, job)
        _apply_args(job, args)
        progress = None if args.quiet else ProgressPrinter("bake:")
        outcome = bake_object(obj, context.evaluated_depsgraph_get(), job, progress=progress)
    except BakeError as exc:
        return _refuse(exc)
    for warning in outcome.warnings:
        print(f"warning: {_one_line(warning)}", file=sys.stderr)
    if not args.quiet:
        _print_summary(obj, outcome)
    return 0


def _open_blend(bpy, blend):
    """Open the .blend file of ``--blend`` (nothing when not given)."""
    from displaced_normals.core.errors import BakeError
    if not blend:
        return
    path = os.path.abspath(blend)
    if not os.path.isfile(path):
        raise BakeError(f"no such .blend file: {blend}")
    try:
        bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    except RuntimeError as exc:
        detail = str(exc).strip().splitlines()[-1].removeprefix("Error: ")
        raise BakeError(f"cannot open {blend}: {detail}") from None


def _target_object(bpy, args, job):
    """The object to bake: the demo sphere (which also sets the demo's job), the one named by
    ``--object``, or the active object."""
    from displaced_normals.core.errors import BakeError
    from displaced_normals.core.expression import PAPER_EXPRESSION
    from displaced_normals.operators.bridge import demo
    if args.demo:
        job.source, job.expression = 'EXPRESSION', PAPER_EXPRESSION
        job.width = job.height = demo.DEMO_SIZE
        return demo.build_demo_object(bpy.context)
    if args.object:
        obj = bpy.data.objects.get(args.object)
        if obj is None:
            raise BakeError(f"no object named '{args.object}' in the file")
        return obj
    obj = bpy.context.view_layer.objects.active
    if obj is None:
        raise BakeError("no active object: name one with --object NAME")
    return obj


def _apply_args(job, args):
    """The command line's settings over the job's (the scene's panel settings)."""
    if args.expr is not None:
        job.source, job.expression = 'EXPRESSION', args.expr
    if args.node_group is not None:
        job.source, job.node_group = 'NODE_GROUP', args.node_group
    if args.size is not None:
        job.width, job.height = args.size
    for name in ("scale", "margin", "blur", "uv_map"):
        if getattr(args, name) is not None:
            setattr(job, name, getattr(args, name))
    for name in ("space", "green", "maps", "method"):
        if getattr(args, name) is not None:
            setattr(job, name, getattr(args, name).upper())
    job.filepath = os.path.abspath(args.output) if args.output else ""
    job.apply_material = False
    if args.half:
        job.half = True


def _print_summary(obj, outcome):
    r = outcome.result
    stages = ", ".join(f"{k} {v:.2f}" for k, v in r.timings.items())
    seconds = outcome.seconds
    print(f"baked '{obj.name}' {r.settings.width}x{r.settings.height} ({r.covered} texels, "
          f"UV map '{outcome.uv_map}') in {sum(seconds.values()):.2f} s")
    print(f"  steps (s): mesh {seconds['mesh']:.2f}, bake {seconds['bake']:.2f}, "
          f"file {seconds['file']:.2f}, images {seconds['images']:.2f}")
    print(f"  bake stages (s, summed over threads): {stages}")
    if outcome.filepath:
        print(f"  wrote {outcome.filepath}")


def _exit(code):
    """Exit with ``code``; where the bpy module's teardown would crash, skip it."""
    if "bpy" in sys.modules and _PACKAGE in sys.modules:
        from displaced_normals.operators.bridge import compat
        if compat.teardown_crashes():
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    _exit(main())
