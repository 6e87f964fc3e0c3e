"""What to bake: :class:`BakeSettings`, the one source of every default and limit.

The Scene settings of the panel (``operators/bridge/props.py``), the front ends' ``Job``
and ``bake.py`` all take their defaults and bounds from here.
"""

import os
from dataclasses import dataclass

import numpy as np

from .errors import SettingsError

NORMAL_MAPS = ("normal", "geometric_normal", "geometric_displaced_normal", "displaced_normal")
# maps of the displacement itself: the height along the base normal (one channel), the offset
# (object or tangent space, three), and the displaced surface's mean curvature (one channel)
DISPLACEMENT_MAPS = ("height", "displacement", "curvature")
POSITION_MAPS = ("position", "displaced_position")
ALL_MAPS = NORMAL_MAPS + DISPLACEMENT_MAPS + POSITION_MAPS
# the maps a bake makes Blender images of (the positions are in files only)
IMAGE_MAPS = NORMAL_MAPS + DISPLACEMENT_MAPS
# the maps of one channel (EXR layer ``<name>.Y``, 16-bit grey PNG); the others have three
SCALAR_MAPS = ("height", "curvature")
# maps that need the displacement's offsets at the texels (the smooth method evaluates them
# only then: its normals need only the derivatives)
OFFSET_MAPS = DISPLACEMENT_MAPS + ("displaced_position",)
SOURCES = ("EXPRESSION", "NODE_GROUP", "MATERIAL")
SPACES = ("TANGENT", "OBJECT")
GREENS = ("OPENGL", "DIRECTX")
# the two named sets of ``maps``; it may also be a tuple of map names (see :func:`parse_maps`)
MAP_SETS = ("DISPLACED", "ALL")
BITANGENTS = ("PIXEL", "VERTEX")
# Blender's margin types: the surface across the nearest seam, baked (ADJACENT_FACES), or the
# nearest covered texel copied outward (EXTEND)
MARGIN_TYPES = ("ADJACENT_FACES", "EXTEND")
# samples per texel: a square grid of n x n in each texel
SAMPLE_COUNTS = (1, 4, 9, 16, 25, 36, 49, 64)
# SMOOTH: displace the smooth surface the mesh stands for, normals from derivatives
# (core/smooth.py); PAPER: the paper's four steps on the flat triangles (core/pipeline.py)
METHODS = ("SMOOTH", "PAPER")

DEFAULT_EXPRESSION = "0.02 * sin(60 * u) * sin(60 * v)"
DEFAULT_SIZE = 1024
DEFAULT_MARGIN = 16
MAX_SIZE = 32768
MAX_MARGIN = 1024
MAX_BLUR = 64
MIN_TILE = 16
DEFAULT_TILE = 256

# bytes per texel the curvature map needs besides itself while the bake runs (the displaced
# positions, float64, and normals, float32, of every texel, and its island)
CURVATURE_BYTES = 40
# bytes per texel of an output map: normal maps are float32 RGBA (so that Blender images take
# them without a copy), position maps float32 RGB; a Blender float image is RGBA float32 too
NORMAL_MAP_BYTES = 16
POSITION_MAP_BYTES = 12
IMAGE_BYTES = 16


def map_channels(name):
    """Channels of a map: 1 for a scalar map, else 3."""
    return 1 if name in SCALAR_MAPS else 3


def map_bytes(name):
    """Bytes per texel of a baked map."""
    return NORMAL_MAP_BYTES if name in NORMAL_MAPS else 4 * map_channels(name)


def parse_maps(value):
    """The maps of a bake as :class:`BakeSettings` holds them: ``"DISPLACED"``, ``"ALL"`` or a
    tuple of map names in file order (:data:`ALL_MAPS`). ``value``: one of those, either set's
    name in any case, a comma-separated list of names, or a list of names; raises
    SettingsError for anything else."""
    if isinstance(value, str):
        if value.strip().upper() in MAP_SETS:
            return value.strip().upper()
        names = [n.strip() for n in value.split(",")]
    elif isinstance(value, (list, tuple, set, frozenset)) and all(isinstance(n, str) for n in value):
        names = [n.strip() for n in value]
    else:
        raise SettingsError(f"maps must be displaced, all or a list of map names, got {value!r}")
    names = [n.lower() for n in names if n]
    unknown = [n for n in names if n not in ALL_MAPS]
    if unknown or not names:
        what = f"unknown map '{unknown[0]}'" if unknown else "no map named"
        raise SettingsError(f"maps: {what}: choose displaced, all or names of {', '.join(ALL_MAPS)}")
    chosen = tuple(n for n in ALL_MAPS if n in names)
    return "DISPLACED" if chosen == ("displaced_normal",) else chosen


@dataclass
class BakeSettings:
    """What to bake. Sizes in texels; ``space``, ``green``, ``maps``, ``bitangent``,
    ``margin_type`` and ``method`` are upper-case names (one of SPACES, GREENS, MAP_SETS,
    BITANGENTS, MARGIN_TYPES, METHODS); ``maps`` may also be a tuple of map names (see
    :func:`parse_maps`, which :meth:`validate` applies)."""

    width: int = DEFAULT_SIZE
    height: int = DEFAULT_SIZE
    scale: float = 1.0
    space: str = "TANGENT"
    green: str = "OPENGL"
    margin: int = DEFAULT_MARGIN
    margin_type: str = "ADJACENT_FACES"
    blur: int = 0
    maps: str = "DISPLACED"
    samples: int = 1
    bitangent: str = "PIXEL"
    method: str = "SMOOTH"
    tile: int = DEFAULT_TILE
    threads: int = 0  # 0: one per core

    def validate(self):
        """Raise SettingsError for a value out of range or of the wrong type; returns self
        (so that ``settings = BakeSettings(...).validate()`` reads as one step)."""
        self._check_whole_numbers()
        for name in ("width", "height"):
            value = getattr(self, name)
            if not 1 <= value <= MAX_SIZE:
                raise SettingsError(f"{name} must be between 1 and {MAX_SIZE} texels, got {value}")
        if not 0 <= self.margin <= MAX_MARGIN:
            raise SettingsError(f"margin must be between 0 and {MAX_MARGIN} texels, got {self.margin}")
        if not 0 <= self.blur <= MAX_BLUR:
            raise SettingsError(f"blur must be between 0 and {MAX_BLUR} texels, got {self.blur}")
        if self.tile < MIN_TILE:
            raise SettingsError(f"tile must be at least {MIN_TILE} texels, got {self.tile}")
        try:
            scale = float(self.scale)
        except (TypeError, ValueError):
            raise SettingsError(f"scale must be a number, got {self.scale!r}") from None
        if not np.isfinite(scale):
            raise SettingsError("scale must be finite")
        if self.samples not in SAMPLE_COUNTS:
            raise SettingsError(f"samples must be one of {', '.join(map(str, SAMPLE_COUNTS))}, got {self.samples}")
        self.maps = parse_maps(self.maps)
        for name, allowed in (("space", SPACES), ("green", GREENS), ("bitangent", BITANGENTS),
                              ("margin_type", MARGIN_TYPES), ("method", METHODS)):
            value = getattr(self, name)
            if value not in allowed:
                raise SettingsError(f"{name} must be one of {', '.join(a.lower() for a in allowed)}, "
                                    f"got {value!r}")
        return self

    def _check_whole_numbers(self):
        for name in ("width", "height", "margin", "blur", "samples", "tile", "threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise SettingsError(f"{name} must be a whole number, got {value!r}")

    @property
    def map_names(self):
        """The maps this bake makes, in file order."""
        maps = parse_maps(self.maps)
        if maps == "ALL":
            return ALL_MAPS
        return ("displaced_normal",) if maps == "DISPLACED" else maps

    def wants(self, *names):
        """Whether this bake makes any of the maps ``names``."""
        return any(n in self.map_names for n in names)

    @property
    def wants_offsets(self):
        """Whether a map of this bake needs the displacement's offsets at the texels."""
        return self.wants(*OFFSET_MAPS)
    @property
    def normal_map_names(self):
        return tuple(n for n in self.map_names if n in NORMAL_MAPS)

    @property
    def grid(self):
        """Sub-samples per texel along each axis (sqrt of ``samples``)."""
        return int(round(self.samples ** 0.5))

    @property
    def worker_count(self):
        return self.threads or os.cpu_count() or 1

    def output_bytes(self, curvature_inputs=True):
        """Bytes of the baked maps and the coverage mask (and, with ``curvature_inputs``, what a
        differenced curvature map holds until the tiles are done)."""
        inputs = CURVATURE_BYTES if curvature_inputs and self.wants("curvature") else 0
        per_texel = (sum(map_bytes(n) for n in self.map_names) + inputs + 1) + (4 if self.samples > 1 else 0)
        return self.width * self.height * per_texel
