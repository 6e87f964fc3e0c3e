"""OBJECT_OT_bake_displaced_normals_selected: bake every selected mesh, each into its own images
(and file, with ``{object}`` in the file name).

An object that cannot be baked is reported and the others are baked. The bakes run one after
the other, synchronously.
"""

import bpy

from ..core import paths
from ..core.errors import BakeError, OutputError
from .bridge import status
from .bridge.status import sentence


def selected_meshes(context):
    return sorted((o for o in context.selected_objects if o.type == 'MESH'), key=lambda o: o.name)


def check_selection(props, objects):
    """Refuse what cannot work for several objects, before any bake."""
    if len(objects) > 1 and props.image_name:
        raise OutputError("an image name takes one object's map: clear Image to bake several objects")
    if len(objects) > 1 and props.filepath and not paths.has_object_token(props.filepath):
        raise OutputError(f"several objects bake into one file: put {paths.OBJECT_TOKEN} in the file name")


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

    def execute(self, context):
        from dataclasses import replace

        from .bridge.job import Job, bake_object
        props = context.scene.displaced_normals
        objects = selected_meshes(context)
        try:
            check_selection(props, objects)
        except BakeError as exc:
            self.report({'ERROR'}, sentence(str(exc)))
            return {'CANCELLED'}
        status.clear(context.scene)
        job, baked, failed, notes = Job.from_settings(props), [], [], []
        for obj in objects:
            try:
                outcome = bake_object(obj, context.evaluated_depsgraph_get(),
                                      replace(job, filepath=paths.object_path(job.filepath, obj.name)))
            except BakeError as exc:
                failed.append(obj.name)
                self.report({'WARNING'}, f"{obj.name}: {sentence(str(exc))}")
                notes.append(f"{obj.name}: {exc}")
                continue
            baked.append(obj.name)
            notes += [f"{obj.name}: {w}" for w in outcome.warnings]
        status.set_warnings(context.scene, notes)
        if not baked:
            self.report({'ERROR'}, f"No object baked ({len(failed)} failed)")
            return {'CANCELLED'}
        self.report({'INFO'}, f"Baked {len(baked)} of {len(objects)} objects"
                              + (f"; failed: {', '.join(failed)}" if failed else ""))
        return {'FINISHED'}
