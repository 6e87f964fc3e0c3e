"""The N-panel of the 3D View: tab "Displaced Normals", laid out as Blender's own panels
(a main panel with the displacement and the bake button, sub-panels for output and quality)."""

import bpy


def _settings(context):
    return context.scene.displaced_normals


class DisplacedNormalsPanel:
    """Where every panel of the extension sits (Blender's own panels share such a mixin)."""

    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Displaced Normals"

    def _layout(self):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        return layout


class VIEW3D_PT_displaced_normals(DisplacedNormalsPanel, bpy.types.Panel):
    bl_idname = "VIEW3D_PT_displaced_normals"
    bl_label = "Displaced Normals"

    def draw(self, context):
        layout = self._layout()
        props = _settings(context)
        layout.prop(props, "source")
        if props.source == 'EXPRESSION':
            layout.prop(props, "expression", text="Expression")
        elif props.source == 'MATERIAL':
            text, icon = material_line(context)
            layout.label(text=text, icon=icon)
        else:
            row = layout.row(align=True)
            row.prop(props, "node_group")
            row.operator("node.dnb_new_displacement_group", text="", icon='ADD')
            text = node_group_line(props.node_group)
            if text:
                layout.label(text=text, icon='NODETREE')
        layout.prop(props, "scale")
        layout.separator()
        col = layout.column()
        col.scale_y = 1.4
        col.operator("object.bake_displaced_normals", icon='RENDER_STILL')
        layout.operator("object.bake_displaced_normals_selected", icon='SELECT_EXTEND')
        for text, icon in status_lines(context):
            layout.label(text=text, icon=icon)


def node_group_line(group):
    """How the bake would evaluate ``group``: by its compiled twin, or by Blender and why."""
    from ..operators.bridge import node_eval, node_twin, status
    try:
        output = node_eval.check_group(group)
    except node_eval.NodeGroupError:
        return ""
    why = node_twin.twin_reason(group, output)
    return status.sentence("Evaluated by Blender: " + why if why else "Evaluated by its compiled twin")


def material_line(context):
    """(text, icon): the materials whose displacement the bake takes, and those without."""
    from ..operators.bridge import material_eval, material_inspect, status
    obj = context.active_object
    text = material_inspect.summary(obj)
    ok = obj is not None and obj.type == 'MESH' and any(d for _, _, d in material_inspect.slot_materials(obj))
    if ok:
        text += f"; evaluated {material_eval.evaluation_of(obj)}"
    return status.sentence(text), ('MATERIAL' if ok else 'ERROR')


def status_lines(context):
    """(text, icon) lines under the bake button: why the active object cannot be baked, or
    which image it bakes into; then the last bake's warnings."""
    from ..operators.bridge import status
    from ..operators.bridge.images import target_name
    from ..operators.bridge.mesh_data import cannot_bake
    obj = context.active_object
    reason = cannot_bake(obj)
    if reason:
        lines = [(status.sentence(reason), 'ERROR')]
    else:
        props = _settings(context)
        first = "displaced_normal"
        if props.maps == 'CHOSEN' and props.chosen_maps and first not in props.chosen_maps:
            from ..core.settings import IMAGE_MAPS
            first = next((n for n in IMAGE_MAPS if n in props.chosen_maps), None)
        if first is None:
            lines = [(f"Bakes '{obj.name}' into files only (the positions)", 'IMAGE_DATA')]
        else:
            image = target_name(obj.name, first, props.image_name)
            lines = [(f"Bakes '{obj.name}' into '{image}'", 'IMAGE_DATA')]
    return lines + [(status.sentence(w), 'ERROR') for w in status.warnings(context.scene)]


class VIEW3D_PT_displaced_normals_output(DisplacedNormalsPanel, bpy.types.Panel):
    bl_idname = "VIEW3D_PT_displaced_normals_output"
    bl_label = "Output"
    bl_parent_id = "VIEW3D_PT_displaced_normals"

    def draw(self, context):
        layout = self._layout()
        props = _settings(context)
        col = layout.column(align=True)
        col.prop(props, "width", text="Size X")
        col.prop(props, "height", text="Y")
        layout.prop(props, "space")
        row = layout.row()
        row.active = props.space == 'TANGENT'
        row.prop(props, "green")
        row = layout.row()
        row.active = props.space == 'TANGENT'
        row.prop(props, "bitangent")
        layout.prop(props, "maps")
        if props.maps == 'CHOSEN':
            layout.column(align=True).prop(props, "chosen_maps")
        layout.prop_search(props, "image_name", bpy.data, "images", text="Image")
        layout.prop(props, "filepath")
        layout.prop(props, "udim")
        row = layout.row()
        row.active = props.filepath.lower().endswith(".exr")
        row.prop(props, "half")
        layout.prop(props, "apply_material")


class VIEW3D_PT_displaced_normals_quality(DisplacedNormalsPanel, bpy.types.Panel):
    bl_idname = "VIEW3D_PT_displaced_normals_quality"
    bl_label = "Quality"
    bl_parent_id = "VIEW3D_PT_displaced_normals"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self._layout()
        props = _settings(context)
        obj = context.active_object
        if obj is not None and obj.type == 'MESH':
            layout.prop_search(props, "uv_map", obj.data, "uv_layers", text="UV Map")
        else:
            layout.prop(props, "uv_map")
        col = layout.column(align=True)
        col.prop(props, "margin_type", text="Margin Type")
        col.prop(props, "margin", text="Size")
        layout.prop(props, "method")
        row = layout.row()
        row.active = props.method == 'PAPER'
        row.prop(props, "blur")
        layout.prop(props, "samples")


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
