"""Fingerprints of bakes: what ``bake.py --jobs ... --skip-existing`` compares.

A job's fingerprint is a digest of the .blend file's content, the job's object and settings
and the extension's version. Every file a job writes records it (an EXR header attribute, a
PNG text chunk; ``core.io.files``), followed, for a UDIM set, by the tiles of the set:
``<digest>;1001,1002``. A job is up to date when every file it would write exists and records
its fingerprint.
"""

import glob
import hashlib
import json
import os
import tomllib

from . import files, paths

_MANIFEST = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "blender_manifest.toml")
_BLOCK = 1 << 20


def extension_version():
    """The version in blender_manifest.toml ("" where it cannot be read)."""
    try:
        with open(_MANIFEST, "rb") as f:
            return str(tomllib.load(f).get("version", ""))
    except (OSError, tomllib.TOMLDecodeError):
        return ""


def file_digest(path):
    """SHA-256 of a file's content, read a block at a time."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_BLOCK), b""):
            h.update(block)
    return h.hexdigest()


def of_task(task, blend_digest, version):
    """The fingerprint of a task (``core.jobs.jobfile.tasks``): hex digest of its inputs."""
    record = {"blend": blend_digest, "object": task["object"], "values": task["values"], "version": version,
              "format": os.path.splitext(task["output"])[1].lower()}
    text = json.dumps(record, sort_keys=True, default=list)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def recorded(fingerprint, tiles=None):
    """What a file records: the fingerprint, and a UDIM set's tiles."""
    return fingerprint if not tiles else f"{fingerprint};{','.join(str(t) for t in sorted(tiles))}"


def up_to_date(output, fingerprint, maps=None):
    """Whether the files of ``output`` (a path, or a ``<UDIM>`` pattern; with ``{map}``, one per
    map of ``maps``, the job's maps setting: None, not given, takes every map whose file exists,
    at least one) all exist and record ``fingerprint``. Returns the list of those files, or None."""
    if paths.has_map_token(output):
        from ..settings import ALL_MAPS, BakeSettings
        names = BakeSettings(maps=maps).map_names if maps is not None else [
            n for n in ALL_MAPS if glob.glob(glob.escape(paths.map_path(output, n)).replace(
                glob.escape(paths.UDIM_TOKEN), "[0-9]" * 4)) or os.path.exists(paths.map_path(output, n))]
        found = [up_to_date(paths.map_path(output, n), fingerprint) for n in names]
        if not names or any(f is None for f in found):
            return None
        return [p for f in found for p in f]
    if not paths.has_udim_token(output):
        return [output] if files.read_fingerprint(output) == fingerprint else None
    # <UDIM> in the file's name, or a folder's (a folder per tile)
    found = sorted(glob.glob(glob.escape(output).replace(glob.escape(paths.UDIM_TOKEN), "[0-9]" * 4)))
    for path in found:
        mark = files.read_fingerprint(path)
        digest, _, tiles = mark.partition(";")
        if digest == fingerprint and tiles:
            wanted = paths.tile_paths(output, [int(t) for t in tiles.split(",")])
            if all(files.read_fingerprint(p) == mark for p in wanted.values()):
                return list(wanted.values())
            return None
    return None
