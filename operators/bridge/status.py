"""What the panel shows of the last bake: its warnings, kept until the next bake starts.

Runtime state only (nothing is saved in the file): a list per scene, keyed by the scene's
name as the panel sees it, forgotten when a file is loaded.
"""

import bpy

_warnings = {}


@bpy.app.handlers.persistent
def _forget(*_args):
    """A file was loaded: the warnings were about another file's scenes."""
    _warnings.clear()


def register():
    if _forget not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(_forget)


def unregister():
    if _forget in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_forget)
    _warnings.clear()


def set_warnings(scene, warnings):
    """Remember ``warnings`` (list of str) as the last bake's in ``scene``."""
    _warnings[scene.name] = list(warnings)


def clear(scene):
    _warnings.pop(scene.name, None)


def warnings(scene):
    """The warnings of the last bake in ``scene`` (an empty list when it had none)."""
    return list(_warnings.get(scene.name, ()))


def sentence(text):
    """A message as the interface shows it (reports, panel labels, poll messages): core
    messages start in lower case, so that front ends can embed them; here the first letter
    becomes a capital."""
    return text[:1].upper() + text[1:]
