"""Job files checked without Blender: every refusal before any job runs, the layering of
[defaults] and jobs, relative paths, and the expansion into one task per object."""

import os

import pytest

from displaced_normals.core.io import fingerprint
from displaced_normals.core.io.files import write_exr, write_png
from displaced_normals.core.jobs import jobfile, options


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "a.blend").write_bytes(b"BLENDER-v400 a")
    (tmp_path / "b.blend").write_bytes(b"BLENDER-v400 b")
    (tmp_path / "out").mkdir()
    return tmp_path


def load(folder, text):
    path = folder / "jobs.toml"
    path.write_text(text)
    return jobfile.load(str(path))


BASE = '[defaults]\nsize = 64\nexpr = "0.01 * u"\n'


def test_defaults_layering_sources_and_relative_paths(folder):
    jobs = load(folder, BASE + '''
[[job]]
blend = "a.blend"
object = "Rock"
output = "out/rock.exr"
margin = 4

[[job]]
blend = "b.blend"
object = ["Oak", "Pine"]
output = "out/{object}.<UDIM>.png"
node_group = "Bark"
size = "32x16"
''')
    assert [j["index"] for j in jobs] == [1, 2]
    assert jobs[0]["blend"] == str(folder / "a.blend") and jobs[0]["output"] == str(folder / "out" / "rock.exr")
    assert jobs[0]["values"] == {"size": (64, 64), "expr": "0.01 * u", "margin": 4}
    # the job's source replaces the defaults' one; its size overrides the defaults'
    assert jobs[1]["values"] == {"size": (32, 16), "node_group": "Bark"}
    tasks = jobfile.tasks(jobs, list_objects=None)
    assert [(t["object"], os.path.basename(t["output"])) for t in tasks] == [
        ("Rock", "rock.exr"), ("Oak", "Oak.<UDIM>.png"), ("Pine", "Pine.<UDIM>.png")]


class Job:
    source, expression, node_group, width, height, margin = 'EXPRESSION', "", "", 0, 0, 0


def test_values_set_a_job_through_the_table():
    job = Job()
    values = {k: options.convert(options.BY_KEY[k], v, k) for k, v in
              {"node_group": "Bark", "size": [32, 16], "margin": 3, "space": "Object"}.items()}
    options.apply(job, values)
    assert (job.source, job.node_group, job.width, job.height, job.margin, job.space) == (
        'NODE_GROUP', "Bark", 32, 16, 3, 'OBJECT')


@pytest.mark.parametrize("body, message", [
    ('[[job]]\nblend = "a.blend"\noutput = "out/x.exr"\ncolour = 1\n', r"job 1: unknown key 'colour' \(keys: blend"),
    ('[[job]]\nblend = "a.blend"\noutput = "out/x.exr"\nsize = 0\n', r"job 1: width must be between 1 and 32768"),
    ('[[job]]\nblend = "a.blend"\noutput = "out/x.exr"\nmargin = 1.5\n', r"job 1: margin must be a whole number"),
    ('[[job]]\nblend = "a.blend"\noutput = "out/x.exr"\nspace = "world"\n', r"space must be one of tangent, object"),
    ('[[job]]\nblend = "a.blend"\noutput = "out/x.exr"\nhalf = "yes"\n', r"half must be true or false"),
    ('[[job]]\nblend = "a.blend"\noutput = "out/x.exr"\nexpr = "u + foo"\n', r"job 1: unknown name 'foo' at column 5"),
    ('[[job]]\nblend = "a.blend"\noutput = "out/x.exr"\nnode_group = "G"\nexpr = "u"\n',
     r"job 1: two displacement sources \(node_group and expr\)"),
    ('[[job]]\nblend = "missing.blend"\noutput = "out/x.exr"\n', r"job 1: no such .blend file: .*missing\.blend$"),
    ('[[job]]\noutput = "out/x.exr"\n', r"job 1: no blend: give blend"),
    ('[[job]]\nblend = "a.blend"\n', r"job 1: no output: give output"),
    ('[[job]]\nblend = "a.blend"\noutput = "a.blend/x.exr"\n',
     r"job 1: cannot make the output folder .*a\.blend: .*a\.blend is a file$"),
    ('[[job]]\nblend = "a.blend"\nobject = ["A", "B"]\noutput = "a.blend/new/{object}/x.exr"\n',
     r"job 1: cannot make the output folder .*\{object\}: .*a\.blend is a file$"),
    ('[[job]]\nblend = "a.blend"\nobject = ["A", "plain"]\noutput = "out/{object}/x.exr"\n',
     r"job 1 'plain': cannot make the output folder .*out/plain: .*out/plain is a file$"),
    ('[[job]]\nblend = "a.blend"\nall = true\noutput = "out/{object}/x.exr"\n',
     r"job 1 'plain': cannot make the output folder"),
    ('[[job]]\nblend = "a.blend"\noutput = "out/x.jpg"\n', r"unsupported output type '\.jpg'"),
    ('[[job]]\nblend = "a.blend"\nobject = ["A", "B"]\noutput = "out/x.exr"\n',
     r"several objects bake into one file: put \{object\} in the output name, as in x_\{object\}\.exr"),
    ('[[job]]\nblend = "a.blend"\nall = true\nobject = "A"\noutput = "out/{object}.exr"\n', r"object or all"),
    ('[[job]]\nblend = "a.blend"\nudim = true\noutput = "out/x.exr"\n',
     r"put <UDIM> in the output name, as in x\.<UDIM>\.exr"),
    ('[[job]]\nblend = "a.blend"\nobject = "A"\noutput = "out/x.exr"\n[[job]]\nblend = "b.blend"\n'
     'object = "B"\noutput = "out/x.exr"\n', r"job 1 and job 2 both write .*x\.exr"),
    ('[[job]]\nblend = "a.blend"\nobject = "A"\noutput = "out/x.<UDIM>.exr"\n[[job]]\nblend = "b.blend"\n'
     'object = "B"\noutput = "out/x.1002.exr"\n', r"job 1 and job 2 both write"),
    ('[[job]]\nblend = "a.blend"\nobject = ["a/b", "a_b"]\noutput = "out/{object}.exr"\n',
     r"job 1 writes .* two objects"),
    ('[job]\nblend = 1\n', r"jobs.toml: no \[\[job\]\] tables"),
    ('[[job]\n', r"jobs.toml: "),
    ('[render]\nx = 1\n[[job]]\nblend = "a.blend"\n', r"unknown table or key 'render'"),
])
def test_refusals_before_any_job(folder, body, message):
    import re
    (folder / "out" / "plain").write_bytes(b"a file where a folder per object would go")
    before = sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))
    with pytest.raises(jobfile.JobFileError) as info:
        jobfile.tasks(load(folder, body), list_objects=lambda blend: ["A", "plain"])
    text = str(info.value)
    assert re.search(message, text), text
    assert "\n" not in text
    assert sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) == sorted(before + ["jobs.toml"])


def test_two_jobs_into_missing_folders_are_checked_and_create_nothing(folder):
    """Folders that do not exist are no refusal: they are made as the files are written, so
    checking a job file creates none (a refused one leaves nothing behind)."""
    jobs = load(folder, BASE + '''
[[job]]
blend = "a.blend"
object = "Rock"
output = "new/deeper/rock.<UDIM>.exr"

[[job]]
blend = "b.blend"
object = ["Oak", "Pine"]
output = "new/{object}/<UDIM>/bark.png"
''')
    tasks = jobfile.tasks(jobs, list_objects=None)
    assert [(t["object"], os.path.relpath(t["output"], folder)) for t in tasks] == [
        ("Rock", os.path.join("new", "deeper", "rock.<UDIM>.exr")),
        ("Oak", os.path.join("new", "Oak", "<UDIM>", "bark.png")),
        ("Pine", os.path.join("new", "Pine", "<UDIM>", "bark.png"))]
    assert not (folder / "new").exists()
    # the same file with a third job refused: still nothing made
    path = folder / "jobs.toml"
    path.write_text(path.read_text() + '[[job]]\nblend = "a.blend"\nobject = "X"\noutput = "a.blend/x.exr"\n')
    with pytest.raises(jobfile.JobFileError, match="job 3: cannot make the output folder"):
        jobfile.load(str(path))
    assert not (folder / "new").exists()


def test_fingerprints_change_with_the_blend_the_settings_and_are_read_back(folder):
    task = {"object": "Rock", "values": {"size": (64, 64)}, "output": str(folder / "out" / "r.exr")}
    digest = fingerprint.file_digest(str(folder / "a.blend"))
    fp = fingerprint.of_task(task, digest, "1.0.0")
    assert fp != fingerprint.of_task(dict(task, values={"size": (32, 32)}), digest, "1.0.0")
    assert fp != fingerprint.of_task(task, fingerprint.file_digest(str(folder / "b.blend")), "1.0.0")
    assert fp != fingerprint.of_task(task, digest, "1.0.1")
    import numpy as np
    rgb = np.full((4, 4, 3), 0.5, np.float32)
    assert fingerprint.up_to_date(task["output"], fp) is None  # missing
    write_exr(task["output"], {"displaced_normal": rgb})
    assert fingerprint.up_to_date(task["output"], fp) is None  # no fingerprint
    write_exr(task["output"], {"displaced_normal": rgb}, fingerprint=fp)
    assert fingerprint.up_to_date(task["output"], fp) == [task["output"]]
    # a UDIM set is up to date only while every tile it recorded is there
    pattern = str(folder / "out" / "t.<UDIM>.png")
    mark = fingerprint.recorded(fp, [1001, 1002])
    for n in (1001, 1002):
        write_png(pattern.replace("<UDIM>", str(n)), rgb, fingerprint=mark)
    assert fingerprint.up_to_date(pattern, fp) == [pattern.replace("<UDIM>", n) for n in ("1001", "1002")]
    os.unlink(pattern.replace("<UDIM>", "1002"))
    assert fingerprint.up_to_date(pattern, fp) is None
    # and one whose tiles each have their folder (<UDIM> in a folder's name)
    pattern = str(folder / "out" / "<UDIM>" / "t.png")
    assert fingerprint.up_to_date(pattern, fp) is None
    for n in (1001, 1002):
        write_png(pattern.replace("<UDIM>", str(n)), rgb, fingerprint=mark)
    assert fingerprint.up_to_date(pattern, fp) == [pattern.replace("<UDIM>", n) for n in ("1001", "1002")]
