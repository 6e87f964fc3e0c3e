"""One bake of one object, shared by the operator and ``bake.py``.

Everything a user can get wrong is checked before anything is baked or written; then the
maps are baked, the file (if any) is written atomically, and only then are Blender images
created or replaced. A failure at any step leaves the user's images and files as they were.
"""

import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field, fields, replace

import bpy
import numpy as np

from ...core import displacement as core_displacement
from ...core.errors import OutputError, SettingsError
from ...core.expression import compile_expression
from ...core.io import files, paths
from ...core.io.fingerprint import recorded
from ...core.pipeline import drive, estimate_memory, iter_bake
from ...core.settings import DEFAULT_EXPRESSION, IMAGE_BYTES, NORMAL_MAPS, BakeSettings, map_channels, parse_maps
from ...core.udim import UdimBake
from . import images
from .mesh_data import check_object, extract_soup

_DEFAULTS = BakeSettings()
# fields of Job that the panel has no settings for
_NOT_SETTINGS = ("threads", "fingerprint", "images")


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
    margin_type: str = _DEFAULTS.margin_type
    blur: int = _DEFAULTS.blur
    maps: str = _DEFAULTS.maps
    samples: int = _DEFAULTS.samples
    bitangent: str = _DEFAULTS.bitangent
    method: str = _DEFAULTS.method
    filepath: str = ""
    udim: bool = False
    half: bool = False
    image_name: str = ""
    apply_material: bool = False
    # not panel settings: threads of the bake (0: one per core), the fingerprint recorded in
    # the files written (see core.io.fingerprint), and whether the maps also go into Blender
    # images (bake.py and batch jobs write files only: images would be saved nowhere)
    threads: int = 0
    fingerprint: str = ""
    images: bool = True

    @classmethod
    def from_settings(cls, props):
        values = {}
        for f in fields(cls):
            if f.name in _NOT_SETTINGS:
                continue
            value = getattr(props, f.name)
            if f.name == "node_group":
                value = value.name if value is not None else ""
            elif f.name == "filepath" and value:
                value = bpy.path.abspath(value)
            elif f.name == "samples":
                value = int(value)  # an enum of counts
            elif f.name == "maps" and value == 'CHOSEN':
                # the panel's multi-select (none chosen: the displaced normal map, the default)
                value = parse_maps(sorted(props.chosen_maps) or "DISPLACED")
            values[f.name] = value
        return cls(**values)

    def core_settings(self):
        return BakeSettings(width=self.width, height=self.height, scale=self.scale,
                            space=self.space, green=self.green, margin=self.margin,
                            margin_type=self.margin_type, blur=self.blur, maps=self.maps,
                            samples=self.samples, bitangent=self.bitangent, method=self.method,
                            threads=self.threads)

    @property
    def is_udim(self):
        """A UDIM bake: the setting, or ``<UDIM>`` in the file name."""
        return bool(self.udim or paths.has_udim_token(self.filepath))


@dataclass
class Outcome:
    """What a finished bake made.

    Attributes
    ----------
    result : core.pipeline.BakeResult
    images : list of bpy.types.Image, the displaced normal map's first
    filepath : str, the file written ("" when none; a UDIM bake: the path with ``<UDIM>``)
    uv_map : str, the UV map baked
    seconds : dict of step ("mesh", "bake", "file", "images") -> seconds
    warnings : list of str, the bake's warnings (see ``BakeResult.warnings``)
    files : list of str, every file written (one per tile in a UDIM bake, one per map in PNG)
    ranges : dict of path -> float, the range of each PNG map of values written (height,
        displacement: see ``core.io.files.encode_values``)
    evaluation : str, how the source was evaluated where it says ("" otherwise: the materials
        by Geometry Nodes twins or by Cycles)
    """

    result: object
    images: list
    filepath: str
    uv_map: str
    seconds: dict
    warnings: list = field(default_factory=list)
    files: list = field(default_factory=list)
    ranges: dict = field(default_factory=dict)
    evaluation: str = ""


def available_memory():
    """Bytes of memory the system can give the process, or None where it cannot be read:
    Linux's MemAvailable (free pages plus the caches it can drop), else the free pages."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def displacement_for(job, obj=None):
    """The displacement source of a job: an expression, a node group evaluator, or the
    materials of ``obj`` evaluated by Cycles."""
    if job.source == 'EXPRESSION':
        return compile_expression(job.expression)
    if job.source == 'NODE_GROUP':
        from . import node_eval, node_twin
        source = node_eval.NodeGroupDisplacement.from_name(job.node_group)
        # every node with a compiled twin: the group as an expression, evaluated by the bake
        twin = node_twin.twin_of(source.group, source.output)
        if twin is not None:
            return twin
        source.evaluation = (f"the node group '{source.group.name}' by Blender "
                             f"({node_twin.twin_reason(source.group, source.output)})")
        return source
    if job.source == 'MATERIAL':
        from . import material_eval
        return material_eval.MaterialDisplacement(obj)
    raise SettingsError(f"unknown displacement source {job.source!r}")


def check_udim_path(path, udim):
    """Refuse a UDIM bake into a file name without ``<UDIM>``."""
    if udim and path and not paths.has_udim_token(path):
        stem, ext = os.path.splitext(os.path.basename(path))
        raise OutputError(f"a UDIM bake writes one file per tile: put {paths.UDIM_TOKEN} in the file name, "
                          f"as in {stem}.{paths.UDIM_TOKEN}{ext}")


def check_map_path(path, settings):
    """Refuse a PNG file for several maps without ``{map}`` in its name, and ``{map}`` in an EXR
    file's (which holds every map)."""
    if not path:
        return
    if path.lower().endswith(".png"):
        count = len(settings.map_names)
        if count > 1 and not paths.has_map_token(path):
            stem = os.path.splitext(os.path.basename(path))[0]
            raise OutputError(f"a PNG file holds one map and this bake makes {count}: put {paths.MAP_TOKEN} in the "
                              f"file name, as in {stem}_{paths.MAP_TOKEN}.png, or write an EXR file")
    elif paths.has_map_token(path):
        raise OutputError(f"an EXR file holds every map as a layer: {paths.MAP_TOKEN} in its name is for PNG files")


def check_job(job, obj=None):
    """Every refusal that needs no baking. Returns (core settings, displacement, output path).
    ``obj`` is the object to bake (the material source reads its materials)."""
    settings = job.core_settings().validate()
    if job.source == 'MATERIAL':
        check_object(obj)
    displacement = displacement_for(job, obj)
    if job.source == 'MATERIAL' and job.images:
        from .material_inspect import check_not_reading
        check_not_reading(displacement.displaced, images.target_names(obj.name, settings, job.image_name).values())
    path = files.check_output_path(job.filepath) if job.filepath else ""
    check_udim_path(path, job.is_udim)
    check_map_path(path, settings)
    if job.is_udim:  # one tile at a time, grown by the margin and the halo
        grow = 2 * (settings.margin + 1 + 2 * settings.blur)
        settings = replace(settings, width=settings.width + grow, height=settings.height + grow)
    # and Blender's float RGBA image of each normal map, and the EXR writer's copies
    need = estimate_memory(settings, displacement)
    if job.images:
        need += settings.width * settings.height * IMAGE_BYTES * len(images.target_names("", settings))
    if path.lower().endswith(".exr"):
        channels = sum(map_channels(n) for n in settings.map_names) + 1
        need += files.exr_bytes(settings.width, settings.height, channels, job.half)
    free = available_memory()
    if free is not None and need > free:
        raise SettingsError(
            f"a {settings.width}x{settings.height} bake needs about {need / 2**30:.1f} GB of memory "
            f"and {free / 2**30:.1f} GB are available: bake smaller or with fewer maps")
    return job.core_settings().validate(), displacement, path


# the tiles of a bake driven between the interface's events whose source runs alone on the
# interface's thread (Cycles' bake of a material: one Cycles bake per tile), texels a side: a
# tile of 256 took up to 0.41 s at 2048, one of 128 about a quarter of that
INTERACTIVE_TILE = 128


class BakeRun:
    """One bake in three phases, so that a modal operator can drive the middle one:

    ``BakeRun(...)`` checks everything and reads the mesh (raising BakeError, with nothing
    changed, for any mistake); :meth:`steps` is the bake generator; :meth:`complete` writes
    the file and the images. A UDIM bake writes each tile's files to temporaries as the tile
    is done (memory holds one tile); :meth:`complete` moves them in.
    """

    def __init__(self, obj, depsgraph, job):
        t0 = time.perf_counter()
        self.obj, self.job, self.udim = obj, job, job.is_udim
        self.settings, self.displacement, self.path = check_job(job, obj)
        check_object(obj)
        images.check_targets(images.target_names(obj.name, self.settings, job.image_name).values(), self.udim)
        if job.apply_material:
            check_apply(self.settings)
        self.soup, self.uv_name = extract_soup(obj, depsgraph, job.uv_map,
                                               need_tangents=self.settings.space == 'TANGENT',
                                               extra=getattr(self.displacement, "corner_data", ()))
        check_displacement_uv(obj, self.settings, self.uv_name)
        self.udim_bake = UdimBake(self.soup, self.displacement, self.settings) if self.udim else None
        if self.udim and self.path and os.path.dirname(self.path) != paths.fixed_folder(self.path):
            for number in self.udim_bake.tiles:  # a folder per tile: each must be possible
                files.check_output_path(paths.tile_path(self.path, number))
        self.staged, self.image_dir = None, None
        self.ranges = {}
        self.seconds = {"mesh": time.perf_counter() - t0, "file": 0.0}

    def steps(self, interactive=False):
        """The bake generator (``core.pipeline.iter_bake``, or one per UDIM tile): yields
        ``(done, total)`` and returns the BakeResult (a UdimResult). The displacement's
        temporary data lives only while it runs; closing it removes every temporary file.
        ``interactive``: the steps are driven between the interface's events, where a source
        that runs alone on this thread (Cycles' bake of a material) bakes tiles of at most
        INTERACTIVE_TILE texels a side, so that no step holds the interface long (the same
        maps; more, smaller Cycles bakes)."""
        t0 = time.perf_counter()
        try:
            core_displacement.prepare(self.displacement)
            if interactive and core_displacement.is_exclusive(self.displacement):
                self._smaller_tiles()
            if self.udim:
                result = yield from self._udim_steps()
            else:
                result = yield from iter_bake(self.soup, self.displacement, self.settings)
        finally:
            core_displacement.release(self.displacement)
        self.seconds["bake"] = time.perf_counter() - t0 - self.seconds["file"]
        return result

    def _smaller_tiles(self):
        if self.settings.tile > INTERACTIVE_TILE:
            self.settings = replace(self.settings, tile=INTERACTIVE_TILE)
            if self.udim_bake is not None:
                self.udim_bake.settings = replace(self.udim_bake.settings, tile=INTERACTIVE_TILE)

    def _udim_steps(self):
        # the Blender image's tiles go through files: a folder only when the bake makes images
        self.staged = files.StagedFiles()
        self.image_dir = tempfile.mkdtemp(prefix="dnb-udim-") if self.job.images else None
        try:
            return (yield from self.udim_bake.steps(self._store_tile))
        except BaseException:
            self._discard()
            raise

    def _store_tile(self, number, result):
        """One finished tile: its file (staged) and its Blender image tiles (temporary files)."""
        t0 = time.perf_counter()
        if self.path:
            # a UDIM set's files record its tiles too (core.io.fingerprint)
            mark = recorded(self.job.fingerprint, self.udim_bake.tiles) if self.job.fingerprint else ""
            self.ranges.update(write_file(paths.tile_path(self.path, number), result, self.job.half, mark,
                                          self.staged))
        for name in images.target_names("", self.settings) if self.job.images else ():
            rgb = result.maps[name]
            files.write_exr(os.path.join(self.image_dir, f"{name}.{number}.exr"),
                            {"": np.repeat(rgb, 3, axis=2) if rgb.shape[2] == 1 else rgb})
        self.seconds["file"] += time.perf_counter() - t0

    def _discard(self):
        if self.staged is not None:
            self.staged.discard()
        if self.image_dir is not None:
            shutil.rmtree(self.image_dir, ignore_errors=True)
            self.image_dir = None

    def complete(self, result):
        """Write the file (atomically), then the images, then the material; returns an
        :class:`Outcome`. A failed write raises OutputError before any image changes."""
        t0 = time.perf_counter()
        if self.udim:
            written = self.staged.targets
            try:
                self.staged.commit()
                t1 = time.perf_counter()
                made = [images.store_tiled(name, os.path.join(self.image_dir, f"{n}.{paths.UDIM_TOKEN}.exr"),
                                           result.tiles, (self.settings.width, self.settings.height))
                        for n, name in images.target_names(self.obj.name, self.settings, self.job.image_name).items()
                        ] if self.job.images else []
            finally:
                self._discard()
        else:
            if self.path:
                self.ranges.update(write_file(self.path, result, self.job.half, self.job.fingerprint))
            written = map_files(self.path, self.settings) if self.path else []
            t1 = time.perf_counter()
            made = images.store_result(self.obj.name, result, self.job.image_name) if self.job.images else []
        self.seconds["file"] += t1 - t0
        warnings = list(result.warnings)
        if self.job.apply_material:
            from . import material
            made_by_map = dict(zip(images.target_names(self.obj.name, self.settings, self.job.image_name), made))
            warnings += material.apply(self.obj, made_by_map, self.settings.space, self.uv_name)
        self.seconds["images"] = time.perf_counter() - t1
        return Outcome(result, made, self.path, self.uv_name, self.seconds, warnings, written, self.ranges,
                       getattr(self.displacement, "evaluation", ""))


def bake_object(obj, depsgraph, job, progress=None, cancelled=None):
    """Bake ``obj`` with ``job``; returns an :class:`Outcome`. Raises BakeError for a user's
    mistake and BakeCancelled when ``cancelled()`` turns true; either way nothing of the
    user's has changed."""
    run = BakeRun(obj, depsgraph, job)
    result = drive(run.steps(), progress, cancelled)
    return run.complete(result)


def check_apply(settings):
    """Refuse an Apply to Material that has nothing to wire, or a normal map Blender's Normal Map
    node would read wrongly."""
    from .material import applied_map
    wired = applied_map(settings.map_names)
    if wired is None:
        raise SettingsError("Apply to Material needs the displaced normal map, the displacement map or the "
                            "height map: add displaced_normal, displacement or height to the maps")
    if wired == "displaced_normal" and settings.green == 'DIRECTX':
        raise SettingsError("Apply to Material needs OpenGL green, the convention of Blender's "
                            "Normal Map node: bake DirectX maps without it")


def check_displacement_uv(obj, settings, uv_name):
    """Refuse a tangent-space displacement map of a UV map other than the render UV map: Blender's
    Vector Displacement node reads it in the render UV map's tangents."""
    if settings.space != 'TANGENT' or not settings.wants("displacement"):
        return
    render = next((layer.name for layer in obj.data.uv_layers if layer.active_render), uv_name)
    if uv_name != render:
        raise SettingsError(f"a tangent-space displacement map is read in the tangents of the render UV map "
                            f"('{render}'): bake it with that UV map, or in object space, not with '{uv_name}'")


def map_files(path, settings):
    """The files a bake writes to ``path``: one, or a PNG per map with ``{map}``."""
    if path.lower().endswith(".png") and paths.has_map_token(path):
        return [paths.map_path(path, name) for name in settings.map_names]
    return [path]


def write_file(path, result, half=False, fingerprint="", staged=None):
    """The EXR (every map a layer, plus coverage), or the 16-bit PNG of each map (one, or one per
    map with ``{map}`` in the path), with the job's fingerprint; into ``staged``
    (core.io.files.StagedFiles) or atomically now. Returns {path: range} of the PNG maps of
    values written."""
    if path.lower().endswith(".exr"):
        files.write_exr(path, result.maps, result.coverage_values, half=half, fingerprint=fingerprint,
                        staged=staged)
        return {}
    ranges = {}
    with files.StagedFiles() as own:
        target = staged if staged is not None else own
        for name, target_path in zip(result.settings.map_names, map_files(path, result.settings)):
            if name in NORMAL_MAPS:
                files.write_png(target_path, result.maps[name], fingerprint=fingerprint, staged=target)
            else:
                ranges[target_path] = files.write_value_png(target_path, result.maps[name], fingerprint, target)
        if staged is None:
            own.commit()
    return ranges


