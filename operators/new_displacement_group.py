"""NODE_OT_dnb_new_displacement_group: a starter Geometry Nodes group that fits the contract."""

import bpy


class NODE_OT_dnb_new_displacement_group(bpy.types.Operator):
    bl_idname = "node.dnb_new_displacement_group"
    bl_label = "New Displacement Group"
    bl_description = ("Create a Geometry Nodes group with Position, Normal and UV inputs and a Height "
                      "output (a Noise Texture to start from) and bake with it")
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return context.scene is not None

    def execute(self, context):
        from .bridge.node_eval import new_displacement_group
        group = new_displacement_group()
        props = context.scene.displaced_normals
        props.source = 'NODE_GROUP'
        props.node_group = group
        self.report({'INFO'}, f"Created node group '{group.name}'")
        return {'FINISHED'}
