"""Job files: many bakes described in one TOML file.

    [defaults]
    size = 2048
    expr = "0.02 * sin(40 * u)"

    [[job]]
    blend = "rock.blend"
    object = "Rock"
    output = "out/rock.exr"

    [[job]]
    blend = "trees.blend"
    object = ["Oak", "Pine"]          # or: all = true (every mesh with a UV map)
    output = "out/{object}.<UDIM>.png"
    node_group = "Bark"

Keys are ``bake.py``'s long options with ``_`` for ``-`` (the table of ``core.jobs.options``) and
``blend``, ``object``, ``all``, ``output``. A job's keys override ``[defaults]`` (which override
the .blend's panel settings); a job's source (``expr``, ``node_group``...) replaces the
defaults' source. Relative paths are relative to the job file's folder. Everything that can
be checked without Blender is checked by :func:`load` before any job runs.
"""

import os
import re
import tomllib

from ..errors import BakeError
from ..io import files, paths
from . import options

FRONT_KEYS = ("blend", "object", "all", "output")


class JobFileError(BakeError, ValueError):
    """A job file that cannot run: one line saying where and what."""


def load(path):
    """The jobs of a job file, checked: a list of dicts ``{"index", "blend", "objects"
    (list of names, None for the .blend's active object, "ALL"), "output", "values"}``, with
    absolute paths and ``values`` as ``core.jobs.options.convert`` returns them."""
    where = os.path.basename(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise JobFileError(f"no such job file: {path}") from None
    except OSError as exc:
        raise JobFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise JobFileError(f"{where}: {exc}") from None
    unknown = sorted(set(data) - {"defaults", "job"})
    if unknown:
        raise JobFileError(f"{where}: unknown table or key '{unknown[0]}': "
                           "a job file has [defaults] and [[job]] tables")
    defaults = _table(data.get("defaults", {}), f"{where}: [defaults]")
    jobs = data.get("job")
    if not isinstance(jobs, list) or not jobs:
        raise JobFileError(f"{where}: no [[job]] tables: a job file needs at least one")
    folder = os.path.dirname(os.path.abspath(path))
    out = [_job(i, _table(table, f"{where}: job {i}"), defaults, folder, f"{where}: job {i}")
           for i, table in enumerate(jobs, 1)]
    return out


def _table(table, where):
    """A table's keys, each checked and converted."""
    if not isinstance(table, dict):
        raise JobFileError(f"{where} must be a table")
    out = {}
    for key, value in table.items():
        if key in FRONT_KEYS:
            out[key] = _front(key, value, where)
        elif key in options.BY_KEY:
            try:
                out[key] = options.convert(options.BY_KEY[key], value, key)
            except BakeError as exc:
                raise JobFileError(f"{where}: {exc}") from None
        else:
            raise JobFileError(f"{where}: unknown key '{key}' (keys: {', '.join(all_keys())})")
    sources = [k for k in out if k in options.SOURCE_KEYS]
    if len(sources) > 1:
        raise JobFileError(f"{where}: two displacement sources ({sources[0]} and {sources[1]}): give one")
    if "material" in out and out["material"] is not True:
        raise JobFileError(f"{where}: material = true selects the material's displacement; leave it out otherwise")
    return out


def all_keys():
    return FRONT_KEYS + tuple(o.key for o in options.SETTINGS)


def _front(key, value, where):
    if key == "all":
        if not isinstance(value, bool):
            raise JobFileError(f"{where}: all must be true or false, got {value!r}")
        return value
    if key == "object" and isinstance(value, list):
        if not value or not all(isinstance(v, str) and v for v in value):
            raise JobFileError(f"{where}: object must be a name or a list of names")
        return list(value)
    if not isinstance(value, str) or not value:
        raise JobFileError(f"{where}: {key} must be {'a name' if key == 'object' else 'a path'}, got {value!r}")
    return [value] if key == "object" else value


def _job(index, table, defaults, folder, where):
    merged = dict(defaults)
    if any(k in table for k in options.SOURCE_KEYS):
        for key in options.SOURCE_KEYS:
            merged.pop(key, None)
    merged.update(table)
    values = {k: v for k, v in merged.items() if k not in FRONT_KEYS}
    try:
        options.check_values(values)
    except BakeError as exc:
        raise JobFileError(f"{where}: {exc}") from None
    blend = _path(merged.get("blend"), folder, "blend", where)
    if not os.path.isfile(blend):
        raise JobFileError(f"{where}: no such .blend file: {blend}")
    output = _path(merged.get("output"), folder, "output", where)
    objects = _objects(merged, where)
    check_output(output, objects, values, where)
    return {"index": index, "blend": blend, "objects": objects, "output": output, "values": values}


def _path(value, folder, key, where):
    if value is None:
        what = "the .blend file to open" if key == "blend" else "the file to write (.exr or .png)"
        raise JobFileError(f"{where}: no {key}: give {key} = \"...\", {what}")
    return os.path.normpath(os.path.join(folder, os.path.expanduser(value)))


def _objects(merged, where):
    if merged.get("all") and "object" in merged:
        raise JobFileError(f"{where}: give object or all = true, not both")
    if merged.get("all"):
        return "ALL"
    return merged.get("object")


def check_output(output, objects, values, where):
    """Refuse an output that cannot be written, that several objects would share, or whose
    name does not fit a UDIM bake."""
    several = objects == "ALL" or (objects is not None and len(objects) > 1)
    if several and not paths.has_object_token(output):
        stem, ext = os.path.splitext(os.path.basename(output))
        raise JobFileError(f"{where}: several objects bake into one file: put {paths.OBJECT_TOKEN} in the "
                           f"output name, as in {stem}_{paths.OBJECT_TOKEN}{ext}")
    if values.get("udim") and not paths.has_udim_token(output):
        stem, ext = os.path.splitext(os.path.basename(output))
        raise JobFileError(f"{where}: a UDIM bake writes one file per tile: put {paths.UDIM_TOKEN} in the "
                           f"output name, as in {stem}.{paths.UDIM_TOKEN}{ext}")
    if values.get("half") and not output.lower().endswith(".exr"):
        raise JobFileError(f"{where}: half applies to .exr output")
    check_map_token(output, values.get("maps"), where)
    try:
        files.check_output_path(output)
    except BakeError as exc:
        raise JobFileError(f"{where}: {exc}") from None


def check_map_token(output, maps, where):
    """Refuse a PNG output for several maps (``maps`` as the job gives it, None: not given)
    without ``{map}`` in its name, and ``{map}`` in an EXR output's."""
    from ..settings import BakeSettings
    png = output.lower().endswith(".png")
    if png and maps is not None and not paths.has_map_token(output):
        count = len(BakeSettings(maps=maps).map_names)
        if count > 1:
            stem = os.path.splitext(os.path.basename(output))[0]
            raise JobFileError(f"{where}: a PNG file holds one map and this job makes {count}: put "
                               f"{paths.MAP_TOKEN} in the output name, as in {stem}_{paths.MAP_TOKEN}.png")
    if not png and paths.has_map_token(output):
        raise JobFileError(f"{where}: an EXR file holds every map as a layer: {paths.MAP_TOKEN} in its name is for "
                           "PNG files")


def tasks(jobs, list_objects):
    """One task per job and object: dicts ``{"index", "blend", "object" (None: the active
    object), "output", "values"}``. ``list_objects(blend)`` names the objects of an
    ``all = true`` job (it opens the .blend). Refuses two tasks writing the same file, and a
    task whose folder (one per object, with ``{object}`` in a folder's name) cannot be made.
    Creates nothing: the folders are made as the files are written."""
    out, per_object = [], []
    for job in jobs:
        objects = job["objects"]
        names = list_objects(job["blend"]) if objects == "ALL" else (objects or [None])
        for name in names:
            output = paths.object_path(job["output"], name) if name is not None else job["output"]
            out.append({"index": job["index"], "blend": job["blend"], "object": name, "output": output,
                        "values": dict(job["values"])})
            if name is not None and paths.has_object_token(os.path.dirname(job["output"])):
                per_object.append(out[-1])
    check_collisions(out)
    for task in per_object:  # its own folder: load() checked the fixed part above it
        try:
            files.check_output_path(task["output"])
        except BakeError as exc:
            raise JobFileError(f"job {task['index']} '{task['object']}': {exc}") from None
    return out


def _claims(task):
    """A regular expression of the file names a task writes, and one of them."""
    path = os.path.normcase(os.path.abspath(task["output"]))
    token = os.path.normcase(paths.UDIM_TOKEN)
    return re.compile(re.escape(path).replace(re.escape(token), r"\d{4}") + r"\Z"), path.replace(token, "1001")


def check_collisions(tasks_):
    """Refuse two tasks that would write the same file (UDIM sets included)."""
    seen = []
    for task in tasks_:
        regex, sample = _claims(task)
        for other, other_regex, other_sample in seen:
            if other_regex.match(sample) or regex.match(other_sample):
                if other["index"] == task["index"]:
                    raise JobFileError(f"job {task['index']} writes {task['output']} for two objects: "
                                       f"their names differ only in characters a file name cannot hold")
                raise JobFileError(f"job {other['index']} and job {task['index']} both write {task['output']}: "
                                   "give each job its own output")
        seen.append((task, regex, sample))
