"""The N-panel of the 3D View: tab "Displaced Normals"."""

import bpy


class VIEW3D_PT_displaced_normals(bpy.types.Panel):
    bl_idname = "VIEW3D_PT_displaced_normals"
    bl_label = "Displaced Normals"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Displaced Normals"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        props = context.scene.displaced_normals
        layout.prop(props, "source")
        if props.source == 'EXPRESSION':
            layout.prop(props, "expression", text="")
        else:
            row = layout.row(align=True)
            row.prop(props, "node_group")
            row.operator("node.dnb_new_displacement_group", text="", icon='ADD')
        layout.prop(props, "scale")
        col = layout.column(align=True)
        col.prop(props, "width")
        col.prop(props, "height")
        layout.prop(props, "uv_map")
        layout.prop(props, "space")
        if props.space == 'TANGENT':
            layout.prop(props, "green")
        layout.prop(props, "margin")
        layout.prop(props, "blur")
        layout.prop(props, "maps")
        layout.prop(props, "image_name")
        layout.prop(props, "filepath")
        layout.prop(props, "apply_material")
        layout.operator("object.bake_displaced_normals", icon='RENDER_STILL')


classes = (VIEW3D_PT_displaced_normals,)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
