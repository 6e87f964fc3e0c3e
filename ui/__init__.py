"""The N-panel of the 3D View: tab "Displaced Normals", laid out as Blender's own panels
(a main panel with the displacement and the bake button, sub-panels for output and quality)."""

import bpy


def _settings(context):
    return context.scene.displaced_normals


class VIEW3D_PT_displaced_normals(bpy.types.Panel):
    bl_idname = "VIEW3D_PT_displaced_normals"
    bl_label = "Displaced Normals"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Displaced Normals"

    def draw(self, context):
        from ..operators.bake_displaced_normals import cannot_bake
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        props = _settings(context)
        layout.prop(props, "source")
        if props.source == 'EXPRESSION':
            layout.prop(props, "expression", text="Expression")
        else:
            row = layout.row(align=True)
            row.prop(props, "node_group")
            row.operator("node.dnb_new_displacement_group", text="", icon='ADD')
        layout.prop(props, "scale")
        layout.separator()
        obj = context.active_object
        reason = cannot_bake(obj)
        col = layout.column()
        col.scale_y = 1.4
        col.operator("object.bake_displaced_normals", icon='RENDER_STILL')
        if reason:
            layout.label(text=reason[:1].upper() + reason[1:], icon='ERROR')
        else:
            layout.label(text=f"Bakes '{obj.name}' into '{props.image_name or obj.name + '_displaced_normal'}'",
                         icon='IMAGE_DATA')


class VIEW3D_PT_displaced_normals_output(bpy.types.Panel):
    bl_idname = "VIEW3D_PT_displaced_normals_output"
    bl_label = "Output"
    bl_parent_id = "VIEW3D_PT_displaced_normals"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Displaced Normals"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        props = _settings(context)
        col = layout.column(align=True)
        col.prop(props, "width", text="Size X")
        col.prop(props, "height", text="Y")
        layout.prop(props, "space")
        row = layout.row()
        row.active = props.space == 'TANGENT'
        row.prop(props, "green")
        layout.prop(props, "maps")
        layout.prop_search(props, "image_name", bpy.data, "images", text="Image")
        layout.prop(props, "filepath")
        row = layout.row()
        row.active = props.filepath.lower().endswith(".exr")
        row.prop(props, "half")
        layout.prop(props, "apply_material")


class VIEW3D_PT_displaced_normals_quality(bpy.types.Panel):
    bl_idname = "VIEW3D_PT_displaced_normals_quality"
    bl_label = "Quality"
    bl_parent_id = "VIEW3D_PT_displaced_normals"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Displaced Normals"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        props = _settings(context)
        obj = context.active_object
        if obj is not None and obj.type == 'MESH':
            layout.prop_search(props, "uv_map", obj.data, "uv_layers", text="UV Map")
        else:
            layout.prop(props, "uv_map")
        layout.prop(props, "margin")
        layout.prop(props, "blur")


classes = (
    VIEW3D_PT_displaced_normals,
    VIEW3D_PT_displaced_normals_output,
    VIEW3D_PT_displaced_normals_quality,
)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
