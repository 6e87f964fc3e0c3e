"""Everything that touches bpy: mesh extraction, node-group evaluation, images, the operator."""

import bpy

from . import settings
from .bake_displaced_normals import OBJECT_OT_bake_displaced_normals
from .new_displacement_group import NODE_OT_dnb_new_displacement_group

classes = (
    settings.DisplacedNormalsSettings,
    OBJECT_OT_bake_displaced_normals,
    NODE_OT_dnb_new_displacement_group,
)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    settings.register_properties()


def unregister():
    settings.unregister_properties()
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
