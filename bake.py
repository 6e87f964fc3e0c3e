"""Bake displaced normals without the user interface.

    blender -b scene.blend --python-exit-code 1 -P bake.py -- [options]
    python bake.py -- [options]            (with the bpy module installed)
    python bake.py -- --jobs FILE.toml [--workers N | --dask ADDRESS] [--report FILE.json]

Exit status: 0 on success, 2 (with one line "error: ..." on stderr) for bad input,
1 for an internal failure (a bug), 3 when some objects failed and others were baked.
A job run: 0 when every job is done or skipped, 3 when any job failed (whether or not others
were baked), 2 for bad input before any job runs, 1 only for an internal failure.
Settings not given on the command line come from the scene's Displaced Normals panel
settings (or their defaults).
"""

import argparse
import atexit
import importlib.util
import os
import shutil
import sys
import traceback

_HERE = os.path.dirname(os.path.abspath(__file__))
_PACKAGE = "displaced_normals"
# the module search path before Blender's own entries: Dask's local worker processes start
# from it (with Blender's entries first, they would find Blender's pure-Python bpy package)
_PLAIN_PATH = list(sys.path)


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(message)


def _parser():
    from displaced_normals.core.jobs import options
    p = _Parser(prog="bake.py", description="Bake displaced normal maps in texture space.",
                epilog="Options go after '--': blender -b file.blend -P bake.py -- --output out.exr")
    p.add_argument("--blend", metavar="FILE", help="open this .blend file first")
    p.add_argument("--object", metavar="NAME", action="append",
                   help="object to bake (default: the active object); may be given several times")
    p.add_argument("--all", action="store_true", help="bake every mesh object with a UV map in the view layer")
    p.add_argument("--demo", action="store_true",
                   help="bake the paper's example: a 38,016-triangle sphere with its displacement, 1024x1024 "
                        "(it bakes that sphere: --object does not apply)")
    for option in options.SETTINGS:
        kind = {"flag": {"action": "store_true"}, "choice": {"choices": option.choices}}.get(
            option.kind, {"metavar": option.metavar})
        p.add_argument(option.flag, help=option.help, **kind)
    p.add_argument("--output", metavar="PATH", help=".exr (every map as a layer) or .png (16 bits, one map: "
                                                    "{map} stands for the map's name); {object} stands for the "
                                                    "object's name, <UDIM> the tile; without it no file is written")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    jobs = p.add_argument_group("job files")
    jobs.add_argument("--jobs", metavar="FILE.toml",
                      help="run the bakes of a job file (with the bpy module's Python, not under the Blender program)")
    jobs.add_argument("--workers", metavar="N", help="local worker processes (default 1)")
    jobs.add_argument("--dask", metavar="ADDRESS", help="run on a Dask scheduler (tcp://HOST:8786), or local:N")
    jobs.add_argument("--worker-timeout", metavar="SECONDS",
                      help="with --dask: end the jobs left as failed once no worker has been alive for this long "
                           "(default 120)")
    jobs.add_argument("--report", metavar="FILE.json", help="write every job's outcome as JSON")
    jobs.add_argument("--skip-existing", action="store_true",
                      help="skip jobs whose files exist with the fingerprint of the same inputs and settings")
    return p


def parse(argv):
    # an expression may start with a minus ("-0.02*sin(u)"), which argparse takes for an option
    argv = list(argv)
    for i in range(len(argv) - 1):
        if argv[i] == "--expr":
            argv[i:i + 2] = [f"--expr={argv[i + 1]}"]
            break
    args = _parser().parse_args(argv)
    if args.jobs is not None:
        return _parse_jobs(args)
    extra = [k for k in ("workers", "dask", "worker_timeout", "report") if getattr(args, k) is not None] + (
        ["skip_existing"] if args.skip_existing else [])
    if extra:
        raise UsageError(f"--{extra[0].replace('_', '-')} runs the jobs of a job file: give --jobs FILE.toml")
    for name, what in (("blend", "a .blend file"), ("output", "an .exr or .png file")):
        if getattr(args, name) == "":
            raise UsageError(f"--{name} needs {what}, got ''")
    if args.object is not None and "" in args.object:
        raise UsageError("--object needs an object name, got ''")
    if args.all and (args.object or args.demo):
        raise UsageError("give --all or --object (or --demo), not both")
    if args.half and not (args.output or "").lower().endswith(".exr"):
        raise UsageError("--half applies to .exr output: give --output FILE.exr")
    args.values = _values(args)
    return args


def _values(args):
    """The bake settings given, converted (core.jobs.options); a usage error for a bad one."""
    from displaced_normals.core.errors import SettingsError
    from displaced_normals.core.jobs import options
    given = [o for o in options.SETTINGS if getattr(args, o.key) not in (None, False)]
    sources = [o.flag for o in given if o.source]
    if len(sources) > 1:
        raise UsageError(f"give {' or '.join(sources)}, not both")
    try:
        return {o.key: options.convert(o, getattr(args, o.key)) for o in given}
    except SettingsError as exc:
        raise UsageError(str(exc)) from None


def _parse_jobs(args):
    from displaced_normals.core.jobs import options
    # a --jobs run takes only the options of its own group (and --quiet); the others belong in the job file
    front = ("blend", "object", "all", "demo", "output")
    given = [k for k in front + tuple(o.key for o in options.SETTINGS) if getattr(args, k) not in (None, False)]
    if given:
        raise UsageError(f"with --jobs, only --workers, --dask, --worker-timeout, --report, --skip-existing and "
                         f"--quiet may be given: put --{given[0].replace('_', '-')} in the job file")
    if args.workers is not None and args.dask is not None:
        raise UsageError("give --workers or --dask, not both")
    if args.workers is not None:
        if not args.workers.isdecimal() or int(args.workers) < 1:
            raise UsageError(f"--workers must be a whole number of at least 1, got '{args.workers}'")
        args.workers = int(args.workers)
    if args.dask is not None and args.dask.startswith("local:"):
        count = args.dask[6:]
        if not count.isdecimal() or int(count) < 1:
            raise UsageError(f"--dask local:N needs a number of workers, got '{args.dask}'")
    if args.worker_timeout is not None:
        if args.dask is None:
            raise UsageError("--worker-timeout applies to --dask runs (local workers are started by the run)")
        try:
            seconds = float(args.worker_timeout)
        except ValueError:
            seconds = float("nan")
        if not seconds > 0 or seconds == float("inf"):
            raise UsageError(f"--worker-timeout must be a number of seconds above 0, got '{args.worker_timeout}'")
        args.worker_timeout = seconds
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
    load_package()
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
        return _run_jobs(args) if args.jobs is not None else _bake(bpy, args)
    except BrokenPipeError:
        return 1  # the reader of our output went away (bake.py ... | head): nothing to report
    except Exception:  # noqa: BLE001 - the last resort: a traceback and exit status 1
        traceback.print_exc()
        print("error: internal failure (the traceback above is a bug; please report it)", file=sys.stderr)
        return 1


def _refuse(message):
    print(f"error: {_one_line(message)}", file=sys.stderr)
    return 2


def _run_jobs(args):
    """A job file's bakes on worker processes; returns the exit status: 2 for bad input before
    any job runs, then 0 when every job is done or skipped, 3 when any failed (whatever became
    of the workers and the scheduler: every job ends with a status)."""
    from displaced_normals.core.errors import BakeError
    from displaced_normals.operators.bridge import batch
    try:
        run = batch.JobRun(args.jobs, args.skip_existing, args.quiet)
    except BakeError as exc:
        return _refuse(exc)
    try:
        return run.run(args.workers or 1, args.dask, _PLAIN_PATH, args.worker_timeout)
    finally:
        if args.report:
            run.write_report(args.report)


def _bake(bpy, args):
    """The bake of the command line, of one object or several; returns the exit status."""
    package = load_package()
    from displaced_normals.core.errors import BakeError
    from displaced_normals.operators.bridge.job import Job
    try:
        _open_blend(bpy, args.blend)
        if not hasattr(bpy.types.Scene, "displaced_normals"):
            package.register()
            # the bpy module of Blender 4.2 and 4.5 crashes at exit with classes still registered
            atexit.register(package.unregister)
        job = Job.from_settings(bpy.context.scene.displaced_normals)
        names = _target_objects(bpy, args, job)
        _apply_args(job, args)
        _check_outputs(job.filepath, names)
    except BakeError as exc:
        return _refuse(exc)
    failed = sum(not _bake_one(bpy, name, job, args, several=len(names) > 1) for name in names)
    if failed < len(names) and not job.filepath:
        print("warning: no --output: the maps are in this session's Blender images only, and no file was "
              "written", file=sys.stderr)
    if not failed:
        return 0
    return 3 if failed < len(names) else 2


def _bake_one(bpy, name, job, args, several):
    """Bake the object ``name``; prints its error, warnings and summary. True when baked."""
    from dataclasses import replace

    from displaced_normals.core.errors import BakeError
    from displaced_normals.core.io import paths
    from displaced_normals.core.jobs.progress import ProgressPrinter
    from displaced_normals.operators.bridge.job import bake_object
    progress = None if args.quiet else ProgressPrinter(f"bake '{name}':" if several else "bake:")
    _say_compiling(not args.quiet)
    try:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise BakeError(f"no object named '{name}' in the file")
        outcome = bake_object(obj, bpy.context.evaluated_depsgraph_get(),
                              replace(job, filepath=paths.object_path(job.filepath, name)), progress=progress)
    except BakeError as exc:
        _refuse(f"'{name}': {exc}" if several else exc)
        return False
    for warning in outcome.warnings:
        print(f"warning: {_one_line(warning)}", file=sys.stderr)
    if not args.quiet:
        _print_summary(obj, outcome)
    return True


_COMPILING = {
    "bake": "compiling numba's kernels (the first bake after installing, DNB_ACCEL=numba: once, about 10 to 30 s)...",
    "setup": "compiling numba's set-up kernels (the first mesh of 250,000 triangles or more after installing, "
             "DNB_ACCEL=numba: once, about 15 to 45 s)...",
    "expression": "compiling the displacement's kernels (its first bake on this machine: once, up to a few "
                  "seconds)...",
}


def _say_compiling(say):
    """A line when a bake compiles numba's kernels (DNB_ACCEL=numba, numba's cache without
    them): its progress lines stop while they compile."""
    from displaced_normals.core import compiled
    compiled.announce((lambda part: print(_COMPILING[part], flush=True)) if say else None)


def _check_outputs(path, names):
    """Several objects need ``{object}`` in the output, and names that stay apart in it; every
    object's file must be possible (its folder writable, or one that can be made) before any
    object is baked."""
    from displaced_normals.core.errors import OutputError
    from displaced_normals.core.io import files, paths
    if not path:
        return
    if len(names) > 1 and not paths.has_object_token(path):
        stem, ext = os.path.splitext(os.path.basename(path))
        raise OutputError(f"{len(names)} objects bake into one file: put {paths.OBJECT_TOKEN} in --output, "
                          f"as in {stem}_{paths.OBJECT_TOKEN}{ext}")
    seen = {}
    for name in names:
        other = seen.setdefault(paths.object_path(path, name), name)
        if other != name:
            raise OutputError(f"'{other}' and '{name}' would write the same file "
                              f"{paths.object_path(path, name)}: rename one of them")
        files.check_output_path(paths.object_path(path, name))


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


def _target_objects(bpy, args, job):
    """Names of the objects to bake: the demo sphere (which also sets the demo's job), those
    named by ``--object``, every mesh with a UV map (``--all``), or the active object."""
    from displaced_normals.core.errors import BakeError
    from displaced_normals.core.expression import PAPER_EXPRESSION
    from displaced_normals.operators.bridge import batch, demo
    if args.demo:
        job.source, job.expression = 'EXPRESSION', PAPER_EXPRESSION
        job.width = job.height = demo.DEMO_SIZE
        return [demo.build_demo_object(bpy.context).name]
    if args.all:
        names = batch.mesh_names(bpy.context.view_layer)
        if not names:
            raise BakeError("--all found no mesh object with a UV map in the view layer")
        return names
    if args.object:
        return list(dict.fromkeys(args.object))
    obj = bpy.context.view_layer.objects.active
    if obj is None:
        raise BakeError("no active object: name one with --object NAME")
    return [obj.name]


def _apply_args(job, args):
    """The command line's settings over the job's (the scene's panel settings)."""
    from displaced_normals.core.jobs import options
    options.apply(job, args.values)
    job.filepath = os.path.abspath(args.output) if args.output else ""
    job.apply_material = False
    # the file is the result: Blender images of the maps would be saved nowhere
    job.images = not job.filepath


def _print_summary(obj, outcome):
    r = outcome.result
    stages = ", ".join(f"{k} {v:.2f}" for k, v in r.timings.items())
    seconds = outcome.seconds
    tiles = f" x {len(r.tiles)} UDIM tiles" if getattr(r, "tiles", None) else ""
    print(f"baked '{obj.name}' {r.settings.width}x{r.settings.height}{tiles} ({r.covered} texels, "
          f"UV map '{outcome.uv_map}') in {sum(seconds.values()):.2f} s")
    print(f"  steps (s): mesh {seconds['mesh']:.2f}, bake {seconds['bake']:.2f}, "
          f"file {seconds['file']:.2f}, images {seconds['images']:.2f}")
    print(f"  bake stages (s, summed over threads): {stages}")
    if getattr(r, "path", ""):
        print(f"  path: {r.path}")
    if getattr(outcome, "evaluation", ""):
        print(f"  displacement: {outcome.evaluation}")
    for path in outcome.files:
        scale = outcome.ranges.get(path)
        print(f"  wrote {path}" + ("" if scale is None else
                                   f" (range {scale:.6g}: Displacement node Midlevel 0.5, Scale {2 * scale:.6g})"))


def _remove_session_folder():
    """Blender's own temporary folder of this process (``.../blender_XXXXXX``), which its
    teardown would remove."""
    import bpy
    folder = bpy.app.tempdir.rstrip("/\\")
    if os.path.basename(folder).startswith("blender_"):
        shutil.rmtree(folder, ignore_errors=True)


def _exit(code):
    """Exit with ``code``; where the bpy module's teardown would crash, skip it."""
    if "bpy" in sys.modules and _PACKAGE in sys.modules:
        from displaced_normals.operators.bridge import compat
        if compat.teardown_crashes():
            sys.stdout.flush()
            sys.stderr.flush()
            _remove_session_folder()
            os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    _exit(main())
