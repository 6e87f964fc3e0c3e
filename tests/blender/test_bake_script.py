"""bake.py end to end, as a user runs it: `python bake.py -- ...` in a subprocess."""

import os

import numpy as np
import pytest

from helpers import assert_one_line_error, bake_py

pytest.importorskip("bpy")


def test_demo_all_maps_exr(tmp_path):
    from displaced_normals.core.io.files import read_exr
    out = tmp_path / "demo.exr"
    code, stdout, stderr = bake_py("--demo", "--size", "128", "--maps", "all", "--output", str(out))
    assert code == 0, stderr
    assert "bake: 100%" in stdout and "baked 'DemoSphere' 128x128" in stdout
    layers = read_exr(str(out))
    assert {"displaced_normal", "normal", "geometric_normal", "geometric_displaced_normal",
            "position", "displaced_position", "coverage"} <= set(layers)
    cov = layers["coverage"][..., 0] > 0.5
    assert cov.mean() > 0.95  # the UV sphere's single island fills the square
    # the paper's displacement moves points by at most (2 + 1 + 1) / 80 = 0.05
    move = np.linalg.norm(layers["displaced_position"] - layers["position"], axis=-1)[cov]
    assert 0.01 < move.max() <= 0.05 * np.sqrt(3) + 1e-6
    v = layers["displaced_normal"][cov] * 2 - 1
    assert np.allclose(np.linalg.norm(v, axis=-1), 1.0, atol=1e-4)


def test_png_output_is_16_bit_displaced_normal(tmp_path):
    from displaced_normals.core.io.files import read_exr, read_png
    png, exr = tmp_path / "n.png", tmp_path / "n.exr"
    assert bake_py("--demo", "--size", "64x32", "--output", str(png), "--quiet")[0] == 0
    assert bake_py("--demo", "--size", "64x32", "--output", str(exr), "--quiet")[0] == 0
    data = png.read_bytes()
    assert data[24] == 16 and data[25] == 2  # IHDR bit depth 16, colour type RGB
    a, b = read_png(str(png)), read_exr(str(exr))["displaced_normal"]
    assert a.shape == (32, 64, 3)
    assert np.abs(a - b).max() < 1.0 / 65535 + 1e-6


def test_method_option(tmp_path):
    """--method paper bakes the paper's way (its position map lies on the flat facets of the
    demo's UV sphere), the default the smooth way (on the sphere the corner normals describe)."""
    from displaced_normals.core.io.files import read_exr
    radius = {}
    for method in ("smooth", "paper"):
        out = tmp_path / f"{method}.exr"
        args = ["--demo", "--size", "64x32", "--maps", "all", "--output", str(out), "--quiet"]
        code, _, stderr = bake_py(*(args if method == "smooth" else args + ["--method", method]))
        assert code == 0, stderr
        layers = read_exr(str(out))
        cov = layers["coverage"][..., 0] > 0.5
        radius[method] = np.linalg.norm(layers["position"][cov], axis=-1)
    # the facets' sagitta is 1 - cos(pi / 192) = 1.3e-4; the smooth base is off the sphere by
    # 3.4e-6 (Blender's vertex normals are not exactly radial)
    assert radius["paper"].min() < 1 - 1e-4 and radius["paper"].max() < 1 + 1e-6
    assert np.abs(radius["smooth"] - 1).max() < 1e-5


def test_blend_file_and_named_object(tmp_path):
    import bpy
    bpy.ops.wm.read_homefile(app_template="")
    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8)
    bpy.context.active_object.name = "Rock"
    bpy.ops.mesh.primitive_cube_add()  # active, but not the one we ask for
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    out = tmp_path / "rock.exr"
    code, stdout, stderr = bake_py("--blend", str(blend), "--object", "Rock", "--expr", "0.01*sin(30*u)",
                               "--size", "32", "--output", str(out))
    assert code == 0, stderr
    assert "baked 'Rock'" in stdout and out.exists()


@pytest.mark.parametrize("args, message", [
    (["--size", "abc"], "--size must be N or WxH"),
    (["--size", "0"], "width must be between 1 and"),
    (["--space", "world"], "invalid choice: 'world'"),
    (["--margin", "-1"], "margin must be between 0"),
    (["--scale", "big"], "--scale must be a number"),
    (["--expr", "Px + foo"], "unknown name 'foo' at column 6"),
    (["--expr", "Px.__class__"], "attribute access not allowed"),
    (["--blend", "/nonexistent/x.blend"], "no such .blend file"),
    (["--object", "Nothing"], "no object named 'Nothing'"),
    (["--output", "plain/folder/x.exr"], "cannot make the output folder"),
    (["--output", "x.jpg"], "unsupported output type '.jpg'"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, args, message):
    size = [] if "--size" in args else ["--size", "16"]
    (tmp_path / "plain").write_bytes(b"a file")
    code, stdout, stderr = bake_py(*args, *size, cwd=tmp_path)
    assert_one_line_error(code, stderr, message)
    assert "Traceback" not in stderr
    assert [p.name for p in tmp_path.iterdir()] == ["plain"]


def tree(folder):
    """Every file and folder under ``folder``, relative to it."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_missing_output_folders_are_made(tmp_path):
    """As Blender's render output: the folders of --output are made with their parents, also
    where {object} or <UDIM> stand in a folder's name (a folder per object, per tile)."""
    from displaced_normals.core.io.files import read_exr, read_png
    (tmp_path / "out").mkdir()
    code, stdout, stderr = bake_py("--demo", "--size", "16", "--maps", "all",
                                   "--output", str(tmp_path / "out/new/deeper/{object}/x.exr"))
    assert code == 0 and stderr == "", stderr
    made = tmp_path / "out/new/deeper/DemoSphere/x.exr"
    assert f"wrote {made}" in stdout
    assert tree(tmp_path) == ["out", "out/new", "out/new/deeper", "out/new/deeper/DemoSphere",
                              "out/new/deeper/DemoSphere/x.exr"]  # no temporary left
    assert read_exr(str(made))["displaced_normal"].shape == (16, 16, 3)
    code, _, stderr = bake_py("--demo", "--size", "16", "--quiet", "--output", "tiles/<UDIM>/n_{object}.png",
                              cwd=tmp_path)
    assert code == 0, stderr
    assert [p for p in tree(tmp_path) if p.startswith("tiles")] == [
        "tiles", "tiles/1001", "tiles/1001/n_DemoSphere.png"]
    assert read_png(str(tmp_path / "tiles/1001/n_DemoSphere.png")).shape == (16, 16, 3)


@pytest.mark.parametrize("output", ["plain/x.exr", "plain/new/deeper/x.exr", "plain/{object}/x.png",
                                    "out/plain/<UDIM>/x.png"])
def test_a_folder_under_a_plain_file_is_refused_before_baking(tmp_path, output):
    (tmp_path / "plain").write_bytes(b"a file")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "plain").write_bytes(b"a file")
    before = tree(tmp_path)
    code, stdout, stderr = bake_py("--demo", "--size", "16", "--output", output, cwd=tmp_path)
    assert_one_line_error(code, stderr, "cannot make the output folder ")
    assert stderr.rstrip().endswith("plain is a file")
    assert "bake:" not in stdout and "baked" not in stdout  # refused before anything ran
    assert tree(tmp_path) == before


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root ignores permissions")
def test_a_folder_under_a_read_only_one_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o500)
    try:
        code, stdout, stderr = bake_py("--demo", "--size", "16", "--output", str(ro / "new" / "deeper" / "x.exr"))
        assert_one_line_error(code, stderr, f"cannot make the output folder {ro / 'new' / 'deeper'}: "
                                            f"{ro} is not writable")
        assert "baked" not in stdout
        assert tree(tmp_path) == ["ro"]
    finally:
        os.chmod(ro, 0o700)


def test_half_float_exr(tmp_path):
    import OpenEXR
    out = tmp_path / "h.exr"
    assert bake_py("--demo", "--size", "32", "--half", "--output", str(out), "--quiet")[0] == 0
    with OpenEXR.File(str(out), separate_channels=True) as f:
        pixels = f.channels()["displaced_normal.R"].pixels
    assert pixels.dtype == np.float16 and pixels.shape == (32, 32)


def test_expression_starting_with_a_minus(tmp_path):
    out = tmp_path / "m.png"
    code, _, err = bake_py("--demo", "--size", "16", "--expr", "-0.02*sin(40*u)", "--output", str(out), "--quiet")
    assert code == 0, err
    assert out.exists()


def test_half_needs_an_exr_output(tmp_path):
    code, _, err = bake_py("--demo", "--size", "16", "--half", "--output", str(tmp_path / "x.png"))
    assert code == 2 and err.strip() == "error: --half applies to .exr output: give --output FILE.exr"


def test_without_output_nothing_is_written_and_it_says_so(tmp_path):
    """A bake without --output keeps its maps in the session's images: bake.py warns, once, and
    leaves the folder as it was."""
    code, _, stderr = bake_py("--demo", "--size", "16", "--quiet", cwd=tmp_path)
    assert code == 0, stderr
    assert stderr.strip() == ("warning: no --output: the maps are in this session's Blender images only, "
                              "and no file was written")
    assert list(tmp_path.iterdir()) == []
