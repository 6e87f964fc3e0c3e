"""Everything that touches bpy. The modules here are the operators, one per file;
``bridge/`` is what they stand on: mesh extraction, displacement evaluation by Blender,
images, materials, the Scene settings and the one bake path shared with ``bake.py``."""

import bpy

from .bake_displaced_normals import OBJECT_OT_bake_displaced_normals
from .bake_selected import OBJECT_OT_bake_displaced_normals_selected
from .bridge import props, status
from .new_displacement_group import NODE_OT_dnb_new_displacement_group

classes = (
    *props.classes,
    OBJECT_OT_bake_displaced_normals,
    OBJECT_OT_bake_displaced_normals_selected,
    NODE_OT_dnb_new_displacement_group,
)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    props.register_properties()
    status.register()


def unregister():
    from ..core.compiled import warm_up
    warm_up.stop()  # a warm-up of numba's kernels under way (core.compiled.warm_up) ends with the extension
    status.unregister()
    props.unregister_properties()
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
