"""Differences between the Blender versions we support (4.2 LTS, 4.5 LTS, 5.x), in one place."""

import bpy


def is_module():
    """True when running as the ``bpy`` Python module rather than inside the Blender program."""
    return not bpy.app.binary_path


def teardown_crashes():
    """True for the bpy module of Blender 4.2, whose interpreter teardown crashes once a
    PointerProperty with a poll function has been registered, even after unregistering.
    Front ends then leave with ``os._exit`` once their work is done and flushed."""
    return is_module() and bpy.app.version < (4, 3, 0)


def material_node_tree(material):
    """The material's node tree, turning nodes on where Blender still has that switch
    (4.x; from 5.0 every material has a tree and ``use_nodes`` is deprecated)."""
    if material.node_tree is None or (bpy.app.version < (5, 0, 0) and not material.use_nodes):
        material.use_nodes = True
    return material.node_tree


def max_name_bytes():
    """Longest data-block name in bytes: 63 before Blender 5.0, 255 from 5.0 on."""
    return 255 if bpy.app.version >= (5, 0, 0) else 63


def clip_name(name, reserve=0):
    """``name`` cut (on a character boundary) so that ``reserve`` more bytes still fit in a
    data-block name, as Blender would otherwise cut the whole name itself."""
    return name.encode("utf-8")[:max_name_bytes() - reserve].decode("utf-8", "ignore")
