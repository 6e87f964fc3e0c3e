"""OBJECT_OT_bake_displaced_normals: bake the active object into a Blender image."""

import bpy

from ..core.errors import BakeCancelled, BakeError


def cannot_bake(obj):
    """Why ``obj`` cannot be baked, in a user's words, or None when it can."""
    from .mesh_data import check_object
    try:
        check_object(obj)
    except BakeError as exc:
        return str(exc)
    return None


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
            cls.poll_message_set(reason[0].upper() + reason[1:])
            return False
        return True

    def execute(self, context):
        from . import job as job_module
        obj = context.active_object
        job = job_module.Job.from_settings(context.scene.displaced_normals)
        wm = context.window_manager
        wm.progress_begin(0, 1000)

        def progress(done, total):
            wm.progress_update(int(1000 * done / max(total, 1)))

        try:
            outcome = job_module.run(obj, context.evaluated_depsgraph_get(), job, progress=progress)
        except BakeCancelled:
            self.report({'WARNING'}, "Bake cancelled; the previous image is unchanged")
            return {'CANCELLED'}
        except BakeError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        finally:
            wm.progress_end()
        r = outcome.result
        where = f", saved {bpy.path.basename(outcome.filepath)}" if outcome.filepath else ""
        self.report({'INFO'}, f"Baked {outcome.images[0].name} ({r.settings.width}x{r.settings.height}, "
                              f"{r.covered} texels) in {sum(outcome.seconds.values()):.2f} s{where}")
        return {'FINISHED'}
