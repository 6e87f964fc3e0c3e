"""OBJECT_OT_bake_displaced_normals_selected: bake every selected mesh, each into its own images
(and file, with ``{object}`` in the file name).

An object that cannot be baked is reported and the others are baked. In the user interface
the bakes run one after the other as a modal operator: the status bar shows the object under
way and the progress over all of them, and Esc stops; the objects already finished keep their
images and files, the one under way is abandoned as it was before the bake; an undo, redo, file
load or save (and, for a node group or a material, an edit of the group, the materials or their
images) stops it the same way (``bridge.guard``). In background mode (no event loop) the bakes
run synchronously.
"""

import time

import bpy

from ..core.errors import BakeError, OutputError
from ..core.io import files, paths
from . import bake_displaced_normals as single
from .bridge import status
from .bridge.status import sentence

# time slice of one timer event of the modal bake
_SLICE = 0.05


def selected_meshes(context):
    return sorted((o for o in context.selected_objects if o.type == 'MESH'), key=lambda o: o.name)


def check_selection(props, objects):
    """Refuse what cannot work for several objects, before any bake."""
    if len(objects) > 1 and props.image_name:
        raise OutputError("an image name takes one object's map: clear Image to bake several objects")
    if len(objects) > 1 and props.filepath and not paths.has_object_token(props.filepath):
        raise OutputError(f"several objects bake into one file: put {paths.OBJECT_TOKEN} in the file name")
    if props.filepath:  # every object's file possible (its folder writable, or one that can be made)
        pattern = bpy.path.abspath(props.filepath)
        for obj in objects:
            files.check_output_path(paths.object_path(pattern, obj.name))


class SelectedBake:
    """The bakes of several objects, one at a time: :meth:`start` the next one (a BakeRun, or
    None once none is left), :meth:`finish` or :meth:`fail` it; the tallies and warnings."""

    def __init__(self, context, objects, report):
        from .bridge.job import Job
        self.context, self.objects, self.report = context, list(objects), report
        self.job = Job.from_settings(context.scene.displaced_normals)
        self.next, self.baked, self.failed, self.notes = 0, [], [], []
        self.name = ""  # the object under way

    def start(self):
        """The BakeRun of the next object that can start (a refused one is failed), or None."""
        from dataclasses import replace

        from .bridge.job import BakeRun
        single.warm_up()
        while self.next < len(self.objects):
            obj = self.objects[self.next]
            self.next += 1
            if not single._alive(obj):
                self.name = "(a deleted object)"
                self.fail(BakeError("the object was deleted before its bake"))
                continue
            self.name = obj.name
            job = replace(self.job, filepath=paths.object_path(self.job.filepath, obj.name))
            try:
                return BakeRun(obj, self.context.evaluated_depsgraph_get(), job)
            except BakeError as exc:
                self.fail(exc)
        return None

    def finish(self, run, result):
        """Write the object's file and images; a failed write fails the object only."""
        try:
            outcome = run.complete(result)
        except BakeError as exc:
            self.fail(exc)
            return
        self.baked.append(self.name)
        self.notes += [f"{self.name}: {w}" for w in outcome.warnings]

    def fail(self, exc):
        self.failed.append(self.name)
        self.report({'WARNING'}, f"{self.name}: {sentence(str(exc))}")
        self.notes.append(f"{self.name}: {exc}")

    def fraction(self, done, total):
        """Progress over every object, 0..1000, with the one under way ``done`` of ``total``."""
        return int(1000 * (self.next - 1 + done / max(total, 1)) / max(len(self.objects), 1))

    def end(self, cancelled=()):
        """The closing report; {'FINISHED'} once some object is baked (its images changed)."""
        status.set_warnings(self.context.scene, self.notes)
        failed = f"; failed: {', '.join(self.failed)}" if self.failed else ""
        if cancelled:
            self.report({'WARNING'}, f"Bake cancelled: {len(self.baked)} baked, {len(self.failed)} failed, "
                                     f"{len(cancelled)} cancelled ({', '.join(cancelled)}); the objects "
                                     f"baked keep their maps{failed}")
            return {'FINISHED'} if self.baked else {'CANCELLED'}
        if not self.baked:
            self.report({'ERROR'}, f"No object baked ({len(self.failed)} failed)")
            return {'CANCELLED'}
        self.report({'INFO'}, f"Baked {len(self.baked)} of {len(self.objects)} objects{failed}")
        return {'FINISHED'}

    def cancelled_names(self, under_way):
        """The objects not baked when Esc stops the bakes: the one under way (when
        ``under_way``) and those not started."""
        rest = [o.name if single._alive(o) else "(a deleted object)" for o in self.objects[self.next:]]
        return [self.name, *rest] if under_way else rest


class OBJECT_OT_bake_displaced_normals_selected(bpy.types.Operator):
    bl_idname = "object.bake_displaced_normals_selected"
    bl_label = "Bake Selected"
    bl_description = "Bake every selected mesh into its own images, with the settings of the Displaced Normals panel"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        if not selected_meshes(context):
            cls.poll_message_set("Select the meshes to bake")
            return False
        return True

    def _begin(self, context):
        """The checked selection as a SelectedBake, or None after an error report."""
        objects = selected_meshes(context)
        try:
            check_selection(context.scene.displaced_normals, objects)
        except BakeError as exc:
            self.report({'ERROR'}, sentence(str(exc)))
            return None
        status.clear(context.scene)
        return SelectedBake(context, objects, self.report)

    def execute(self, context):
        from ..core.pipeline import drive
        batch = self._begin(context)
        if batch is None:
            return {'CANCELLED'}
        wm = context.window_manager
        wm.progress_begin(0, 1000)
        try:
            run = batch.start()
            while run is not None:
                try:
                    result = drive(run.steps(), lambda done, total: wm.progress_update(batch.fraction(done, total)))
                except BakeError as exc:
                    batch.fail(exc)
                else:
                    batch.finish(run, result)
                run = batch.start()
        finally:
            wm.progress_end()
        return batch.end()

    def invoke(self, context, event):
        if single.synchronous(context, selected_meshes(context)):
            return self.execute(context)
        self._batch = self._begin(context)
        if self._batch is None:
            return {'CANCELLED'}
        self._run = self._steps = self._guard = None
        wm = context.window_manager
        wm.progress_begin(0, 1000)
        self._timer = wm.event_timer_add(0.02, window=context.window)
        wm.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def _unguard(self):
        if self._guard is not None:
            self._guard.remove()
            self._guard = None

    def _end(self, context, cancelled=()):
        self._unguard()
        if self._steps is not None:
            self._steps.close()  # the bake under way: abandoned, nothing of it written
            self._run = self._steps = None
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        return self._batch.end(cancelled)

    def _advance(self, context):
        """The next object's bake under way, with its status line; False once none is left."""
        self._run = self._batch.start()
        if self._run is None:
            context.window_manager.progress_update(1000)  # every object ended, baked or failed
            return False
        self._steps = self._run.steps(interactive=True)
        # (its node group's or materials' temporary data-blocks guarded, as a single bake's)
        self._guard = single.guard(self._run, self._steps.close)
        context.workspace.status_text_set(f"Baking displaced normals: {self._batch.name} ({self._batch.next} of "
                                          f"{len(self._batch.objects)})... (Esc to cancel)")
        return True

    def modal(self, context, event):
        if self._guard is not None and self._guard.reason is not None:
            self.report({'WARNING'}, f"Bake stopped by {self._guard.reason} during it")
            return self._end(context, self._batch.cancelled_names(self._run is not None))
        if event.type == 'ESC':
            return self._end(context, self._batch.cancelled_names(self._run is not None))
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        if self._run is not None and not single._alive(self._run.obj):
            self._unguard()
            self._steps.close()
            self._run = self._steps = None
            self._batch.fail(BakeError("the object was deleted while it was baked; its bake was stopped"))
        until = time.perf_counter() + _SLICE
        try:
            # another step only while the last one's time fits in the slice (single.modal)
            now = last = 0.0
            while (now := time.perf_counter()) + last < until:
                if self._run is None and not self._advance(context):
                    return self._end(context)
                self._step(context)
                last = time.perf_counter() - now
        except BaseException:
            self._end(context)
            raise
        return {'RUNNING_MODAL'}

    def _step(self, context):
        """One step of the bake under way; its end finishes (or fails) the object."""
        try:
            done, total = next(self._steps)
        except StopIteration as stop:
            run, self._run, self._steps = self._run, None, None
            self._unguard()
            self._batch.finish(run, stop.value)
            return
        except BakeError as exc:
            self._run = self._steps = None
            self._unguard()
            self._batch.fail(exc)
            return
        context.window_manager.progress_update(self._batch.fraction(done, total))
