"""The bake settings a front end can set, in one table: ``bake.py``'s options and the keys of
job files are made from :data:`SETTINGS`, and :func:`apply` sets them on a job.

A row names its key (the job-file key; the command line's option is ``--`` and the key with
``-`` for ``_``), the kind of value, the job attributes it sets and its help. A new bake
setting is one more row (and, where it has limits, its check in ``core.settings``).
"""

from dataclasses import dataclass

from .. import settings as core_settings
from ..errors import SettingsError


@dataclass(frozen=True)
class Option:
    """One setting of a bake.

    Attributes
    ----------
    key : str, the job-file key
    kind : str, one of 'text', 'number', 'whole', 'size', 'choice', 'flag', 'maps' (displaced, all,
        or map names: a comma-separated list, or a job file's list)
    fields : tuple of str, the job attributes it sets (``size``: width and height)
    help : str
    metavar : str or None
    choices : tuple of str, for 'choice' (lower case; the job holds them upper case)
    source : str, the displacement source the key selects ('' for other settings)
    stored : tuple of str or None, for 'choice': the value the job holds for each choice
        (default: the choice in upper case)
    """

    key: str
    kind: str
    fields: tuple
    help: str
    metavar: str = None
    choices: tuple = ()
    source: str = ""
    stored: tuple = None

    @property
    def flag(self):
        return "--" + self.key.replace("_", "-")


def _lower(names):
    return tuple(n.lower() for n in names)


SETTINGS = (
    Option("expr", "text", ("expression",), "displacement expression (height, or 'x, y, z' offset)", "EXPR",
           source="EXPRESSION"),
    Option("node_group", "text", ("node_group",), "Geometry Nodes group giving Height or Offset", "NAME",
           source="NODE_GROUP"),
    Option("material", "flag", (), "displacement from the object's materials", source="MATERIAL"),
    Option("scale", "number", ("scale",), "displacement scale factor (default 1)", "S"),
    Option("size", "size", ("width", "height"), "map size in texels, e.g. 2048 or 2048x1024 (default 1024)", "N|WxH"),
    Option("uv_map", "text", ("uv_map",), "UV map (default: the active render UV map)", "NAME"),
    Option("space", "choice", ("space",), "normal space (default tangent)", choices=_lower(core_settings.SPACES)),
    Option("green", "choice", ("green",), "green channel convention (default opengl)",
           choices=_lower(core_settings.GREENS)),
    Option("margin", "whole", ("margin",), "margin in texels (default 16)", "N"),
    Option("margin_type", "choice", ("margin_type",), "fill the margin with the surface across the nearest seam, "
           "baked (default), or copy the island's border texels outward", choices=("adjacent", "extend"),
           stored=("ADJACENT_FACES", "EXTEND")),
    Option("blur", "whole", ("blur",), "paper method: blur radius of the undisplaced positions, texels "
           "(default 0)", "R"),
    Option("method", "choice", ("method",), "smooth (default): the smooth surface the normals describe, exact "
           "derivatives; paper: the paper's method", choices=_lower(core_settings.METHODS)),
    Option("maps", "maps", ("maps",), "the maps to bake: displaced (the displaced normal map, the default), "
           "all, or a comma-separated list of " + ", ".join(core_settings.ALL_MAPS), "MAPS"),
    Option("samples", "whole", ("samples",), "samples per texel, a square grid: "
           + ", ".join(map(str, core_settings.SAMPLE_COUNTS)) + " (default 1)", "N"),
    Option("bitangent", "choice", ("bitangent",), "tangent space of an engine with per-pixel (Blender, Unreal) "
           "or per-vertex (Unity built-in, xNormal) bitangents (default pixel)",
           choices=_lower(core_settings.BITANGENTS)),
    Option("half", "flag", ("half",), "EXR layers as 16-bit half floats (default 32-bit)"),
    Option("udim", "flag", ("udim",), "bake every UDIM tile the UVs touch (the output name needs <UDIM>)"),
)
BY_KEY = {o.key: o for o in SETTINGS}
SOURCE_KEYS = tuple(o.key for o in SETTINGS if o.source)


def parse_size(value, name="--size"):
    """'N', 'WxH', N or [W, H] -> (w, h)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return value, value
    if isinstance(value, (list, tuple)) and len(value) == 2 and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value):
        return int(value[0]), int(value[1])
    parts = str(value).lower().split("x") if isinstance(value, str) else []
    # isdecimal, not isdigit: int() refuses digits such as '²' that isdigit accepts
    if len(parts) not in (1, 2) or not all(p.strip().lstrip("-").isdecimal() for p in parts):
        raise SettingsError(f"{name} must be N or WxH (like 2048 or 2048x1024), got '{value}'")
    values = [int(p) for p in parts]
    return (values[0], values[0]) if len(values) == 1 else (values[0], values[1])


def convert(option, value, name=None):
    """A value of the command line (str) or of a job file (TOML value) as the job holds it;
    raises SettingsError naming ``name`` (default: the option's flag)."""
    name = name or option.flag
    kind = option.kind
    if kind == "size":
        return parse_size(value, name)
    if kind == "flag":
        if not isinstance(value, bool):
            raise SettingsError(f"{name} must be true or false, got {value!r}")
        return value
    if kind in ("number", "whole"):
        return _number(value, name, float if kind == "number" else int)
    if kind == "maps":
        try:
            return core_settings.parse_maps(value)
        except SettingsError as exc:
            raise SettingsError(f"{name}: {str(exc).removeprefix('maps: ')}") from None
    if not isinstance(value, str):
        raise SettingsError(f"{name} must be text, got {value!r}")
    if kind == "choice":
        if value.lower() not in option.choices:
            raise SettingsError(f"{name} must be one of {', '.join(option.choices)}, got '{value}'")
        if option.stored:
            return option.stored[option.choices.index(value.lower())]
        return value.upper()
    return value


def _number(value, name, kind):
    if isinstance(value, bool) or (kind is int and isinstance(value, float)):
        raise SettingsError(f"{name} must be a {'whole number' if kind is int else 'number'}, got {value!r}")
    try:
        return kind(value)
    except (TypeError, ValueError):
        word = "whole number" if kind is int else "number"
        raise SettingsError(f"{name} must be a {word}, got '{value}'") from None


def apply(job, values):
    """Set converted ``values`` (key -> value as :func:`convert` returns it) on ``job``; a
    source key also selects its source."""
    for key, value in values.items():
        option = BY_KEY[key]
        if option.source:
            job.source = option.source
        if option.kind == "size":
            job.width, job.height = value
        elif option.fields:
            setattr(job, option.fields[0], value)


def check_values(values):
    """Refuse values out of the bake's limits (``core.settings``) and bad expressions, before
    any bake: values as :func:`convert` returns them."""
    fields = {}
    for key, value in values.items():
        option = BY_KEY[key]
        if option.kind == "size":
            fields["width"], fields["height"] = value
        elif not option.source and option.fields and option.fields[0] in _SETTINGS_FIELDS:
            fields[option.fields[0]] = value
    core_settings.BakeSettings(**fields).validate()
    if "expr" in values:
        from ..expression import compile_expression
        compile_expression(values["expr"])


_SETTINGS_FIELDS = set(core_settings.BakeSettings.__dataclass_fields__)
