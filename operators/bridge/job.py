"""One bake of one object, shared by the operator and ``bake.py``.

Everything a user can get wrong is checked before anything is baked or written; then the
maps are baked, the file (if any) is written atomically, and only then are Blender images
created or replaced. A failure at any step leaves the user's images and files as they were.
"""

import os
import time
from dataclasses import dataclass, field, fields

import bpy

from ...core import displacement as core_displacement
from ...core import files
from ...core.errors import SettingsError
from ...core.expression import compile_expression
from ...core.pipeline import drive, estimate_memory, iter_bake
from ...core.settings import DEFAULT_EXPRESSION, IMAGE_BYTES, BakeSettings
from . import images
from .mesh_data import check_object, extract_soup

_DEFAULTS = BakeSettings()


@dataclass
class Job:
    """Plain copy of the settings (see ``DisplacedNormalsSettings`` for their meaning); the
    defaults of the bake's own settings are those of ``core.settings.BakeSettings``."""

    source: str = 'EXPRESSION'
    expression: str = DEFAULT_EXPRESSION
    node_group: str = ""
    scale: float = _DEFAULTS.scale
    width: int = _DEFAULTS.width
    height: int = _DEFAULTS.height
    uv_map: str = ""
    space: str = _DEFAULTS.space
    green: str = _DEFAULTS.green
    margin: int = _DEFAULTS.margin
    blur: int = _DEFAULTS.blur
    maps: str = _DEFAULTS.maps
    method: str = _DEFAULTS.method
    filepath: str = ""
    half: bool = False
    image_name: str = ""
    apply_material: bool = False

    @classmethod
    def from_settings(cls, props):
        values = {}
        for f in fields(cls):
            value = getattr(props, f.name)
            if f.name == "node_group":
                value = value.name if value is not None else ""
            elif f.name == "filepath" and value:
                value = bpy.path.abspath(value)
            values[f.name] = value
        return cls(**values)

    def core_settings(self):
        return BakeSettings(width=self.width, height=self.height, scale=self.scale,
                            space=self.space, green=self.green, margin=self.margin,
                            blur=self.blur, maps=self.maps, method=self.method)


@dataclass
class Outcome:
    """What a finished bake made.

    Attributes
    ----------
    result : core.pipeline.BakeResult
    images : list of bpy.types.Image, the displaced normal map's first
    filepath : str, the file written ("" when none)
    uv_map : str, the UV map baked
    seconds : dict of step ("mesh", "bake", "file", "images") -> seconds
    warnings : list of str, the bake's warnings (see ``BakeResult.warnings``)
    """

    result: object
    images: list
    filepath: str
    uv_map: str
    seconds: dict
    warnings: list = field(default_factory=list)


def available_memory():
    """Bytes of memory available to the process, or None where it cannot be read."""
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def displacement_for(job):
    """The displacement callable of a job (an expression, or a node group evaluator)."""
    if job.source == 'EXPRESSION':
        return compile_expression(job.expression)
    if job.source == 'NODE_GROUP':
        from . import node_eval
        return node_eval.NodeGroupDisplacement.from_name(job.node_group)
    raise SettingsError(f"unknown displacement source {job.source!r}")


def check_job(job):
    """Every refusal that needs no baking. Returns (core settings, displacement, output path)."""
    settings = job.core_settings().validate()
    displacement = displacement_for(job)
    path = files.check_output_path(job.filepath) if job.filepath else ""
    # and Blender's float RGBA image of each normal map, and the EXR writer's copies
    need = estimate_memory(settings) + settings.width * settings.height * IMAGE_BYTES * len(
        settings.normal_map_names)
    if path.lower().endswith(".exr"):
        need += files.exr_bytes(settings.width, settings.height, 3 * len(settings.map_names) + 1, job.half)
    free = available_memory()
    if free is not None and need > free:
        raise SettingsError(
            f"a {settings.width}x{settings.height} bake needs about {need / 2**30:.1f} GB of memory "
            f"and {free / 2**30:.1f} GB are available: bake smaller or with fewer maps")
    return settings, displacement, path


class BakeRun:
    """One bake in three phases, so that a modal operator can drive the middle one:

    ``BakeRun(...)`` checks everything and reads the mesh (raising BakeError, with nothing
    changed, for any mistake); :meth:`steps` is the bake generator; :meth:`complete` writes
    the file and the images.
    """

    def __init__(self, obj, depsgraph, job):
        t0 = time.perf_counter()
        self.obj, self.job = obj, job
        self.settings, self.displacement, self.path = check_job(job)
        check_object(obj)
        images.check_targets(images.target_names(obj.name, self.settings, job.image_name).values())
        if job.apply_material and self.settings.green == 'DIRECTX':
            raise SettingsError("Apply to Material needs OpenGL green, the convention of Blender's "
                                "Normal Map node: bake DirectX maps without it")
        self.soup, self.uv_name = extract_soup(obj, depsgraph, job.uv_map,
                                               need_tangents=self.settings.space == 'TANGENT')
        self.seconds = {"mesh": time.perf_counter() - t0}

    def steps(self):
        """The bake generator (``core.pipeline.iter_bake``): yields ``(done, total)`` and
        returns the BakeResult. The displacement's temporary data lives only while it runs."""
        t0 = time.perf_counter()
        try:
            core_displacement.prepare(self.displacement)
            result = yield from iter_bake(self.soup, self.displacement, self.settings)
        finally:
            core_displacement.release(self.displacement)
        self.seconds["bake"] = time.perf_counter() - t0
        return result

    def complete(self, result):
        """Write the file (atomically), then the images, then the material; returns an
        :class:`Outcome`. A failed write raises OutputError before any image changes."""
        t0 = time.perf_counter()
        if self.path:
            write_file(self.path, result, self.job.half)
        t1 = time.perf_counter()
        self.seconds["file"] = t1 - t0
        made = images.store_result(self.obj.name, result, self.job.image_name)
        if self.job.apply_material:
            from . import material
            material.apply(self.obj, made[0], self.settings.space, self.uv_name)
        self.seconds["images"] = time.perf_counter() - t1
        return Outcome(result, made, self.path, self.uv_name, self.seconds, list(result.warnings))


def bake_object(obj, depsgraph, job, progress=None, cancelled=None):
    """Bake ``obj`` with ``job``; returns an :class:`Outcome`. Raises BakeError for a user's
    mistake and BakeCancelled when ``cancelled()`` turns true; either way nothing of the
    user's has changed."""
    run = BakeRun(obj, depsgraph, job)
    result = drive(run.steps(), progress, cancelled)
    return run.complete(result)


def write_file(path, result, half=False):
    """The EXR (every map a layer, plus coverage) or the 16-bit PNG of the displaced normal map."""
    if path.lower().endswith(".exr"):
        files.write_exr(path, result.maps, result.coverage, half=half)
    else:
        files.write_png(path, result.maps["displaced_normal"])


