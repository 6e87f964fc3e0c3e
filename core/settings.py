"""What to bake: :class:`BakeSettings`, the one source of every default and limit.

The Scene settings of the panel (``operators/bridge/props.py``), the front ends' ``Job``
and ``bake.py`` all take their defaults and bounds from here.
"""

import os
from dataclasses import dataclass

import numpy as np

from .errors import SettingsError

NORMAL_MAPS = ("normal", "geometric_normal", "geometric_displaced_normal", "displaced_normal")
POSITION_MAPS = ("position", "displaced_position")
ALL_MAPS = NORMAL_MAPS + POSITION_MAPS
SOURCES = ("EXPRESSION", "NODE_GROUP", "MATERIAL")
SPACES = ("TANGENT", "OBJECT")
GREENS = ("OPENGL", "DIRECTX")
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

# bytes per texel of an output map: normal maps are float32 RGBA (so that Blender images take
# them without a copy), position maps float32 RGB; a Blender float image is RGBA float32 too
NORMAL_MAP_BYTES = 16
POSITION_MAP_BYTES = 12
IMAGE_BYTES = 16


@dataclass
class BakeSettings:
    """What to bake. Sizes in texels; ``space``, ``green``, ``maps``, ``bitangent``,
    ``margin_type`` and ``method`` are upper-case names (one of SPACES, GREENS, MAP_SETS,
    BITANGENTS, MARGIN_TYPES, METHODS)."""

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
        for name, allowed in (("space", SPACES), ("green", GREENS), ("maps", MAP_SETS), ("bitangent", BITANGENTS),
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
        return ALL_MAPS if self.maps == "ALL" else ("displaced_normal",)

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

    def output_bytes(self):
        """Bytes of the baked maps and the coverage mask."""
        per_texel = sum(NORMAL_MAP_BYTES if n in NORMAL_MAPS else POSITION_MAP_BYTES
                        for n in self.map_names) + 1 + (4 if self.samples > 1 else 0)  # + coverage
        return self.width * self.height * per_texel
