"""One bake of one object, shared by the operator and ``bake.py``.

Everything a user can get wrong is checked before anything is baked or written; then the
maps are baked, the file (if any) is written atomically, and only then are Blender images
created or replaced. A failure at any step leaves the user's images and files as they were.
"""

import os
import time
from dataclasses import dataclass, fields

import bpy

from ..core import files
from ..core.errors import SettingsError
from ..core.expression import compile_expression
from ..core.pipeline import NORMAL_MAPS, BakeSettings, drive, estimate_memory, iter_bake
from . import images
from .mesh_data import check_object, extract_soup
from .settings import DEFAULT_EXPRESSION


@dataclass
class Job:
    """Plain copy of the settings (see ``DisplacedNormalsSettings`` for their meaning)."""

    source: str = 'EXPRESSION'
    expression: str = DEFAULT_EXPRESSION
    node_group: str = ""
    scale: float = 1.0
    width: int = 1024
    height: int = 1024
    uv_map: str = ""
    space: str = 'TANGENT'
    green: str = 'OPENGL'
    margin: int = 16
    blur: int = 0
    maps: str = 'DISPLACED'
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
                            blur=self.blur, maps=self.maps)


@dataclass
class Outcome:
    result: object
    images: list
    filepath: str
    uv_map: str
    seconds: dict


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


def check(job):
    """Every refusal that needs no baking. Returns (core settings, displacement, output path)."""
    settings = job.core_settings().validate()
    displacement = displacement_for(job)
    path = files.check_output_path(job.filepath) if job.filepath else ""
    # and Blender's float RGBA image of each normal map, and the EXR writer's copies
    need = estimate_memory(settings) + settings.width * settings.height * 16 * (
        len([n for n in settings.map_names if n in NORMAL_MAPS]))
    if path.lower().endswith(".exr"):
        need += files.exr_bytes(settings.width, settings.height, 3 * len(settings.map_names) + 1, job.half)
    free = available_memory()
    if free is not None and need > free:
        raise SettingsError(
            f"a {settings.width}x{settings.height} bake needs about {need / 2**30:.1f} GB of memory "
            f"and {free / 2**30:.1f} GB are available: bake smaller or with fewer maps")
    return settings, displacement, path


class Run:
    """One bake in three phases, so that a modal operator can drive the middle one:

    ``Run(...)`` checks everything and reads the mesh; ``steps()`` is the bake generator
    (see ``core.pipeline.iter_bake``); ``complete(result)`` writes the file and the images.
    """

    def __init__(self, obj, depsgraph, job):
        t0 = time.perf_counter()
        self.obj, self.job = obj, job
        self.settings, self.displacement, self.path = check(job)
        check_object(obj)
        images.check_targets(images.target_names(obj.name, self.settings, job.image_name).values())
        if job.apply_material and self.settings.green == 'DIRECTX':
            raise SettingsError("Apply to Material needs OpenGL green, the convention of Blender's "
                                "Normal Map node: bake DirectX maps without it")
        self.soup, self.uv_name = extract_soup(obj, depsgraph, job.uv_map,
                                               need_tangents=self.settings.space == 'TANGENT')
        self.seconds = {"mesh": time.perf_counter() - t0}

    def steps(self):
        t0 = time.perf_counter()
        d = self.displacement
        try:
            if hasattr(d, "prepare"):
                d.prepare(self.obj)
            result = yield from iter_bake(self.soup, d, self.settings)
        finally:
            if hasattr(d, "release"):
                d.release()
        self.seconds["bake"] = time.perf_counter() - t0
        return result

    def complete(self, result):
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
        return Outcome(result, made, self.path, self.uv_name, self.seconds)


def run(obj, depsgraph, job, progress=None, cancelled=None):
    """Bake ``obj`` with ``job``; returns an :class:`Outcome`. Raises BakeError for a user's
    mistake and BakeCancelled when ``cancelled()`` turns true; either way nothing of the
    user's has changed."""
    r = Run(obj, depsgraph, job)
    result = drive(r.steps(), progress, cancelled)
    return r.complete(result)


def write_file(path, result, half=False):
    """The EXR (every map a layer, plus coverage) or the 16-bit PNG of the displaced normal map."""
    if path.lower().endswith(".exr"):
        files.write_exr(path, result.maps, result.coverage, half=half)
    else:
        files.write_png16(path, result.maps["displaced_normal"])


