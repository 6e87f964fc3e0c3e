"""OBJECT_OT_bake_displaced_normals: bake the active object into a Blender image.

In the user interface the bake runs as a modal operator: the thread pool works while
Blender stays responsive, the status bar shows progress and Esc cancels, leaving the
previous image as it was; an undo, redo or file load (and, for a node group or a material,
whose temporary data-blocks live while it runs, a file save or an edit of the group, the
materials or their images) stops it the same way (``bridge.guard``). Bakes in background mode
(no event loop) run synchronously; they print progress when long.
"""

import time

import bpy

from ..core.errors import BakeError
from ..core.jobs.progress import ProgressPrinter
from .bridge import status
from .bridge.mesh_data import cannot_bake
from .bridge.status import sentence

# background bakes longer than this print progress lines
_PRINT_AFTER = 1.0
# time slice of one timer event of the modal bake
_SLICE = 0.05


def synchronous(context, objects=None):
    """True where no event loop will drive a modal bake (background mode, no window). Every
    other bake is modal, whatever its source: an expression's; a node group's and a material's
    (by its Geometry Nodes twins, or by Cycles on tiles small enough for short steps:
    ``BakeRun.steps``), whose temporary data-blocks are guarded against the user's undo, redo,
    file load and save, and edits of the group or materials (bridge.guard). ``objects``: those
    baked (Bake Selected), default the active one."""
    return no_event_loop(context)


def guard(run, halt):
    """The BakeGuard of a modal bake: a node group's (and a material's) stops for undo, redo,
    file load and save and for edits of its group (its materials, and the images they read);
    an expression's for undo, redo and file load (the object it bakes is then another)."""
    from .bridge.guard import BakeGuard
    source, group, materials = run.displacement, None, ()
    while source is not None and group is None and not materials:  # (a source may wrap another in ``source``)
        group = getattr(source, "group", None)
        if getattr(source, "displaced", None):
            materials = list(dict.fromkeys(m for _, m in source.displaced))
        source = getattr(source, "source", None)
    actions = None if group is not None or materials else ("undo_pre", "redo_pre", "load_pre")
    return BakeGuard(halt, group, actions, materials)


def no_event_loop(context):
    return bpy.app.background or context.window is None


def warm_up():
    """In the interface, the first bake after installing takes the numpy path while numba's
    kernels compile in a process of their own for the later bakes (core.compiled.start_warm_up:
    at most once per install, ended with Blender); never in background mode (blender -b, the bpy
    module, farm jobs), whose bakes take the numpy path until ``DNB_ACCEL=numba`` compiles them."""
    if not in_background():
        from ..core import compiled
        compiled.start_warm_up()


def warming(result):
    """The end of a bake's report while numba's kernels compile in the background (the bake took
    the numpy path for it), else ''."""
    from ..core.compiled import COLD, WARMING
    if getattr(result, "path", "").endswith(f"({COLD}{WARMING})"):
        return "; numba's kernels are compiling in the background for the next bakes"
    return ""


def in_background():
    """True in background mode (``blender -b``, the bpy module)."""
    return bool(bpy.app.background)


def _alive(datablock):
    """False once Blender has freed the data-block behind a Python reference."""
    try:
        datablock.name  # noqa: B018 - reading the name is the test
    except ReferenceError:
        return False
    return True


class OBJECT_OT_bake_displaced_normals(bpy.types.Operator):
    bl_idname = "object.bake_displaced_normals"
    bl_label = "Bake Displaced Normals"
    bl_description = ("Bake the normal map of the displaced active mesh in texture space, "
                      "with the settings of the Displaced Normals panel")
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        reason = cannot_bake(context.active_object)
        if reason:
            cls.poll_message_set(sentence(reason))
            return False
        return True

    def _start(self, context):
        from dataclasses import replace

        from ..core.io import paths
        from .bridge.job import BakeRun, Job
        status.clear(context.scene)
        warm_up()
        job = Job.from_settings(context.scene.displaced_normals)
        obj = context.active_object
        # {object} in the file's or a folder's name stands for the object's name, as in Bake Selected
        if obj is not None:
            job = replace(job, filepath=paths.object_path(job.filepath, obj.name))
        return BakeRun(obj, context.evaluated_depsgraph_get(), job)

    def _refuse(self, exc):
        """The one way a bake ends on a user's mistake: an error report, nothing changed."""
        self.report({'ERROR'}, sentence(str(exc)))
        return {'CANCELLED'}

    def _finish(self, context, run, result):
        outcome = run.complete(result)
        r = outcome.result
        where = f", saved {bpy.path.basename(outcome.filepath)}" if outcome.filepath else ""
        tiles = f" x {len(r.tiles)} UDIM tiles" if getattr(r, "tiles", None) else ""
        for warning in outcome.warnings:
            self.report({'WARNING'}, sentence(warning))
        status.set_warnings(context.scene, outcome.warnings)
        what = outcome.images[0].name if outcome.images else "the maps"
        self.report({'INFO'}, f"Baked {what} ({r.settings.width}x{r.settings.height}{tiles}, "
                              f"{r.covered} texels) in {sum(outcome.seconds.values()):.2f} s{where}{warming(r)}")
        return {'FINISHED'}

    def execute(self, context):
        from ..core.pipeline import drive
        wm = context.window_manager
        printer = ProgressPrinter("Bake Displaced Normals:", after=_PRINT_AFTER) if bpy.app.background else None

        def progress(done, total):
            wm.progress_update(int(1000 * done / max(total, 1)))
            if printer:
                printer(done, total)

        wm.progress_begin(0, 1000)
        try:
            run = self._start(context)
            result = drive(run.steps(), progress)
            return self._finish(context, run, result)
        except BakeError as exc:
            return self._refuse(exc)
        finally:
            wm.progress_end()

    def invoke(self, context, event):
        if synchronous(context):
            return self.execute(context)
        try:
            self._run = self._start(context)
        except BakeError as exc:
            return self._refuse(exc)
        self._steps = self._run.steps(interactive=True)
        self._guard = guard(self._run, self._steps.close)
        wm = context.window_manager
        wm.progress_begin(0, 1000)
        self._timer = wm.event_timer_add(0.02, window=context.window)
        wm.modal_handler_add(self)
        context.workspace.status_text_set("Baking displaced normals... (Esc to cancel)")
        return {'RUNNING_MODAL'}

    def _end(self, context):
        self._guard.remove()
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)

    def _stop(self, context, level, message):
        """End the modal bake early (cancelled, or its object deleted): nothing changed."""
        self._steps.close()
        self._end(context)
        self.report({level}, message)
        return {'CANCELLED'}

    def modal(self, context, event):
        if self._guard.reason is not None:
            return self._stop(context, 'WARNING', f"Bake stopped by {self._guard.reason} during it; "
                                                  "the previous image is unchanged")
        if event.type == 'ESC':
            return self._stop(context, 'WARNING', "Bake cancelled; the previous image is unchanged")
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        if not _alive(self._run.obj):
            return self._stop(context, 'ERROR', "The object being baked was deleted; the bake was stopped")
        until = time.perf_counter() + _SLICE
        try:
            # another step only while the last one's time fits in the slice (a step of a node
            # group's bake evaluates the group on a tile: up to about 0.2 s at 2048)
            now = last = 0.0
            while (now := time.perf_counter()) + last < until:
                done, total = next(self._steps)
                last = time.perf_counter() - now
                context.window_manager.progress_update(int(1000 * done / max(total, 1)))
        except StopIteration as stop:
            self._end(context)
            try:
                return self._finish(context, self._run, stop.value)
            except BakeError as exc:
                return self._refuse(exc)
        except BakeError as exc:
            self._end(context)
            return self._refuse(exc)
        except BaseException:
            self._end(context)
            raise
        return {'RUNNING_MODAL'}
