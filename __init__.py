"""Displaced Normal Baker: normal maps of procedurally displaced meshes, baked in texture space.

Registration only; the baking lives in ``core/`` (numpy) and ``operators/`` (Blender).
Sub-packages are imported inside ``register()`` so that ``core`` stays importable without bpy.
"""


def register():
    from . import operators, ui
    operators.register()
    ui.register()


def unregister():
    from . import operators, ui
    ui.unregister()
    operators.unregister()
