"""Output path templates: ``{object}`` (the baked object's name), ``<UDIM>`` (the tile number)
and ``{map}`` (the map's name, for PNG files: one map each).

``rock_{object}.<UDIM>.exr`` bakes object ``Tree`` into ``rock_Tree.1001.exr``,
``rock_Tree.1002.exr``, ... Characters that cannot stand in a file name on some system become
``_`` when a name is put into a path. The tokens stand anywhere in the path: in a folder's name
(``maps/{object}/<UDIM>/normal.exr``) they make that folder one per object or per tile.
"""

import os
import re

OBJECT_TOKEN = "{object}"
MAP_TOKEN = "{map}"
UDIM_TOKEN = "<UDIM>"
# characters Windows, macOS or Linux refuse in a file name, and control characters
_UNSAFE = re.compile(r'[\x00-\x1f\x7f/\\:*?"<>|]')


def safe_file_name(name):
    """``name`` with every character that cannot stand in a file name replaced by ``_`` (and a
    name of only dots, or with leading or trailing spaces, made safe the same way)."""
    out = _UNSAFE.sub("_", str(name))
    out = re.sub(r"^ | $", "_", out)
    if out.strip(".") == "":
        out = "_" * max(len(out), 1)
    return out


def has_object_token(path):
    return OBJECT_TOKEN in str(path)


def has_udim_token(path):
    return UDIM_TOKEN in str(path)


def has_map_token(path):
    return MAP_TOKEN in str(path)


def map_path(pattern, name):
    """``pattern`` with every ``{map}`` replaced by the map's ``name``."""
    return str(pattern).replace(MAP_TOKEN, name)


def object_path(pattern, name):
    """``pattern`` with every ``{object}`` (in the file's name or a folder's) replaced by
    ``name`` made safe for a file name."""
    if not pattern:
        return pattern
    return str(pattern).replace(OBJECT_TOKEN, safe_file_name(name))


def tile_path(pattern, number):
    """``pattern`` with every ``<UDIM>`` (in the file's name or a folder's) replaced by the
    tile ``number``."""
    return str(pattern).replace(UDIM_TOKEN, str(int(number)))


def fixed_folder(path):
    """The deepest folder of ``path`` whose own path holds no token: the folders below it are
    one per object or per tile (``/out/{object}/maps/x.exr`` -> ``/out``)."""
    folder = os.path.dirname(str(path))
    cut = min((i for i in (folder.find(OBJECT_TOKEN), folder.find(UDIM_TOKEN), folder.find(MAP_TOKEN)) if i >= 0),
              default=-1)
    # the parent of the folder whose name holds the token
    return folder if cut < 0 else os.path.dirname(folder[:cut] + "x")


def tile_paths(pattern, numbers):
    """{tile number: path} of a ``<UDIM>`` pattern."""
    return {int(n): tile_path(pattern, n) for n in numbers}
