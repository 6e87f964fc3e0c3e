"""Map files: EXR layers and row order (checked with OpenEXR directly), 16-bit PNG (checked
with an independent chunk parser), atomic writes, output-path refusals and the output folders
made as files are written."""

import os
import struct
import zlib

import numpy as np
import pytest

from displaced_normals.core.io import paths
from displaced_normals.core.io.files import (
    OutputError,
    StagedFiles,
    atomic_write,
    check_output_path,
    read_exr,
    read_png,
    temporaries_of,
    write_exr,
    write_png,
)

OpenEXR = pytest.importorskip("OpenEXR")

HALF_RTOL = 2.0 ** -11      # float16 has an 11-bit significand
PNG16_ATOL = 0.5 / 65535    # rounding to the nearest 16-bit step
PNG8_ATOL = 0.5 / 255


def ramp(h, w, seed=0):
    """A map whose every texel is distinct and whose row index is readable from G."""
    rng = np.random.default_rng(seed)
    m = rng.random((h, w, 3)).astype(np.float32)
    m[..., 1] = (np.arange(h, dtype=np.float32) / h)[:, None]
    return m


# --------------------------------------------------------------------------- EXR

def test_exr_round_trip_and_layout(tmp_path):
    h, w = 7, 5
    dn, gn = ramp(h, w, 1), ramp(h, w, 2)
    coverage = np.random.default_rng(3).random((h, w)) < 0.5
    path = tmp_path / "maps.exr"
    write_exr(str(path), {"displaced_normal": dn, "geometric_normal": gn}, coverage=coverage)

    back = read_exr(str(path))
    assert set(back) == {"displaced_normal", "geometric_normal", "coverage"}
    np.testing.assert_array_equal(back["displaced_normal"], dn)
    np.testing.assert_array_equal(back["geometric_normal"], gn)
    np.testing.assert_array_equal(back["coverage"][..., 0], coverage.astype(np.float32))

    with OpenEXR.File(str(path), separate_channels=True) as f:
        channels = {k: np.array(v.pixels) for k, v in f.channels().items()}
    with OpenEXR.File(str(path)) as f:
        header = dict(f.header())  # the returned dict is emptied when the file closes
    assert set(channels) == {"displaced_normal.R", "displaced_normal.G", "displaced_normal.B",
                             "geometric_normal.R", "geometric_normal.G", "geometric_normal.B", "coverage.Y"}
    for c in channels.values():
        assert c.shape == (h, w) and c.dtype == np.float32
    # row 0 of the array (v = 0, the bottom) is the LAST scanline of the file
    np.testing.assert_array_equal(channels["displaced_normal.G"][-1], dn[0, :, 1])
    np.testing.assert_array_equal(channels["displaced_normal.G"][0], dn[-1, :, 1])
    np.testing.assert_array_equal(channels["displaced_normal.R"], dn[::-1, :, 0])
    np.testing.assert_array_equal(channels["coverage.Y"], coverage[::-1].astype(np.float32))
    dw = header["dataWindow"]
    assert tuple(np.asarray(dw[1]) - np.asarray(dw[0]) + 1) == (w, h)
    # EXR y grows downward from the top of the display window; scanlines stored in that order
    assert header["lineOrder"] == OpenEXR.INCREASING_Y


def test_exr_half(tmp_path):
    h, w = 4, 6
    dn = ramp(h, w, 4) * 3 - 1
    path = tmp_path / "half.exr"
    write_exr(str(path), {"displaced_normal": dn}, half=True)
    with OpenEXR.File(str(path), separate_channels=True) as f:
        channels = {k: np.array(v.pixels) for k, v in f.channels().items()}
    assert all(c.dtype == np.float16 for c in channels.values())
    assert "coverage.Y" not in channels
    back = read_exr(str(path))["displaced_normal"]
    np.testing.assert_allclose(back, dn, rtol=HALF_RTOL, atol=1e-7)
    np.testing.assert_array_equal(back, dn.astype(np.float16).astype(np.float32))
    assert not np.array_equal(back, dn)  # it really was stored at half precision


# --------------------------------------------------------------------------- PNG

def parse_png(data):
    """Independent reader: checks signature, CRCs and IHDR; returns (ihdr dict, rows top first)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, chunks = 8, []
    while pos < len(data):
        n = struct.unpack(">I", data[pos:pos + 4])[0]
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        crc = struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])[0]
        assert zlib.crc32(kind + body) & 0xFFFFFFFF == crc, kind
        chunks.append((kind, body))
        pos += 12 + n
    assert chunks[0][0] == b"IHDR" and chunks[-1][0] == b"IEND"
    w, h, depth, colour, comp, filt, inter = struct.unpack(">IIBBBBB", chunks[0][1])
    raw = zlib.decompress(b"".join(b for k, b in chunks if k == b"IDAT"))
    bpp = 3 * depth // 8
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(h, 1 + w * bpp)
    assert (rows[:, 0] == 0).all()  # filter type None on every row
    dtype = ">u2" if depth == 16 else np.uint8
    px = rows[:, 1:].copy().view(dtype).reshape(h, w, 3).astype(np.float64) / (2 ** depth - 1)
    return dict(w=w, h=h, depth=depth, colour=colour, interlace=inter), px


def test_png16_round_trip_and_row_order(tmp_path):
    h, w = 9, 4
    rgb = ramp(h, w, 5).astype(np.float64)
    rgb[0, 0] = (0.0, 1.0, 0.25)
    path = tmp_path / "map.png"
    write_png(str(path), rgb)
    info, top_first = parse_png(path.read_bytes())
    assert info == dict(w=w, h=h, depth=16, colour=2, interlace=0)
    # the file's first row is the top of the image: the array's last row
    np.testing.assert_allclose(top_first[0], rgb[-1], atol=PNG16_ATOL)
    np.testing.assert_allclose(top_first[::-1], rgb, atol=PNG16_ATOL)
    back = read_png(str(path))
    np.testing.assert_allclose(back, rgb, atol=PNG16_ATOL)
    np.testing.assert_array_equal(back[0, 0], (0.0, 1.0, np.rint(0.25 * 65535) / 65535))


def test_png_clips_out_of_range(tmp_path):
    rgb = np.array([[[-0.5, 1.5, 0.5]]])
    path = tmp_path / "clip.png"
    write_png(str(path), rgb)
    _, px = parse_png(path.read_bytes())
    np.testing.assert_allclose(px[0, 0], [0.0, 1.0, 0.5], atol=PNG16_ATOL)


def test_png8(tmp_path):
    rgb = ramp(5, 3, 6).astype(np.float64)
    path = tmp_path / "map8.png"
    write_png(str(path), rgb, bits=8)
    info, px = parse_png(path.read_bytes())
    assert info["depth"] == 8
    np.testing.assert_allclose(px[::-1], rgb, atol=PNG8_ATOL)
    np.testing.assert_allclose(read_png(str(path)), rgb, atol=PNG8_ATOL)


# --------------------------------------------------------------------------- atomic write

def listing(folder):
    return sorted(os.listdir(folder))


@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyboardInterrupt(), OSError(28, "No space left on device")])
def test_failed_write_keeps_old_file_and_leaves_no_temporary(tmp_path, error):
    path = tmp_path / "map.png"
    path.write_bytes(b"old contents")
    before = listing(tmp_path)
    seen = []

    def writer(tmp):
        seen.append(tmp)
        assert os.path.dirname(tmp) == str(tmp_path)  # beside the target: the move is atomic
        with open(tmp, "wb") as f:
            f.write(b"half a new fi")
        raise error

    expected = OutputError if isinstance(error, OSError) else type(error)
    with pytest.raises(expected):
        atomic_write(str(path), writer)
    assert seen and not os.path.exists(seen[0])
    assert path.read_bytes() == b"old contents"
    assert listing(tmp_path) == before


def test_failed_exr_and_png_writes_keep_old_file(tmp_path, monkeypatch):
    """The real writers, made to fail half-way."""
    exr, png = tmp_path / "a.exr", tmp_path / "a.png"
    exr.write_bytes(b"old exr")
    png.write_bytes(b"old png")
    before = listing(tmp_path)

    class Broken:
        def __init__(self, *a, **k):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *a):
            return False

        def write(self, tmp):
            with open(tmp, "wb") as f:
                f.write(b"partial")
            raise OSError(5, "Input/output error")

    monkeypatch.setattr(OpenEXR, "File", Broken)
    with pytest.raises(OutputError, match="cannot write"):
        write_exr(str(exr), {"displaced_normal": np.zeros((2, 2, 3))})
    monkeypatch.undo()
    import builtins
    real_open = builtins.open

    def failing_open(file, mode="r", *a, **k):
        f = real_open(file, mode, *a, **k)
        if "w" in mode and str(file).endswith(".tmp.png"):
            f.write(b"partial")
            f.close()
            raise OSError(28, "No space left on device")
        return f

    monkeypatch.setattr(builtins, "open", failing_open)
    with pytest.raises(OutputError, match="No space left"):
        write_png(str(png), np.zeros((2, 2, 3)))
    monkeypatch.undo()
    assert exr.read_bytes() == b"old exr" and png.read_bytes() == b"old png"
    assert listing(tmp_path) == before


def test_successful_write_replaces_and_keeps_permissions(tmp_path):
    path = tmp_path / "map.png"
    path.write_bytes(b"old")
    os.chmod(path, 0o640)
    write_png(str(path), np.full((2, 3, 3), 0.5))
    assert path.read_bytes() != b"old"
    assert os.stat(path).st_mode & 0o777 == 0o640
    assert listing(tmp_path) == ["map.png"]
    # a new file gets the usual permissions (umask), not mkstemp's private 0600
    new = tmp_path / "new.exr"
    write_exr(str(new), {"displaced_normal": np.zeros((2, 2, 3))})
    mask = os.umask(0)
    os.umask(mask)
    assert os.stat(new).st_mode & 0o777 == 0o666 & ~mask
    assert listing(tmp_path) == ["map.png", "new.exr"]


# --------------------------------------------------------------------------- paths

def test_check_output_path(tmp_path):
    assert check_output_path(tmp_path / "a.exr") == str(tmp_path / "a.exr")
    assert check_output_path(tmp_path / "A.PNG") == str(tmp_path / "A.PNG")
    rel = check_output_path(os.path.relpath(tmp_path / "b.png"))
    assert os.path.isabs(rel) and rel == str(tmp_path / "b.png")
    for bad in ("a.jpg", "a.tif", "noext", "a.exr.bak"):
        with pytest.raises(OutputError, match="unsupported output type"):
            check_output_path(tmp_path / bad)
    # a missing folder is made when the file is written, not while checking
    deep = tmp_path / "missing" / "deeper" / "a.exr"
    assert check_output_path(deep) == str(deep)
    assert check_output_path(tmp_path / "m" / "{object}" / "<UDIM>" / "a.exr")
    (tmp_path / "dir.png").mkdir()
    with pytest.raises(OutputError, match="is a folder"):
        check_output_path(tmp_path / "dir.png")
    assert listing(tmp_path) == ["dir.png"]  # nothing written while checking


@pytest.mark.parametrize("below", ["a.exr", "sub/a.exr", "sub/deeper/a.exr", "{object}/a.exr",
                                   "sub/<UDIM>/a.exr", "x_{object}_y/a.png"])
def test_a_folder_under_a_plain_file_is_refused(tmp_path, below):
    (tmp_path / "plain").write_bytes(b"a file")
    target = os.path.join(tmp_path, "plain", below)
    with pytest.raises(OutputError) as info:
        check_output_path(target)
    assert str(info.value) == f"cannot make the output folder {os.path.dirname(target)}: {tmp_path / 'plain'} is a file"
    assert listing(tmp_path) == ["plain"]


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root can write anywhere")
def test_check_output_path_read_only_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o500)
    try:
        with pytest.raises(OutputError, match="the output folder is not writable"):
            check_output_path(ro / "a.exr")
        with pytest.raises(OutputError) as info:
            check_output_path(ro / "new" / "deeper" / "a.exr")
        assert str(info.value) == f"cannot make the output folder {ro / 'new' / 'deeper'}: {ro} is not writable"
        # the write itself, had the check been skipped, refuses as clearly and makes nothing
        with pytest.raises(OutputError, match=r"cannot make the output folder .*new.*: Permission denied"):
            write_png(str(ro / "new" / "a.png"), np.zeros((2, 2, 3)))
        assert listing(ro) == []
    finally:
        os.chmod(ro, 0o700)


def test_a_missing_folder_is_asked_of_its_first_existing_ancestor(tmp_path, monkeypatch):
    """What the permission check asks (also where the tests run as root, whom permissions do
    not stop): the first ancestor that exists, for writing and entering."""
    ro = tmp_path / "ro"
    ro.mkdir()
    asked = []
    real = os.access

    def access(path, mode):
        asked.append((str(path), mode))
        return False if str(path) == str(ro) else real(path, mode)
    monkeypatch.setattr(os, "access", access)
    with pytest.raises(OutputError) as info:
        check_output_path(ro / "new" / "{object}" / "a.exr")
    assert str(info.value) == f"cannot make the output folder {ro / 'new' / '{object}'}: {ro} is not writable"
    assert asked == [(str(ro), os.W_OK | os.X_OK)]
    assert check_output_path(tmp_path / "other" / "a.exr")
    assert asked[-1] == (str(tmp_path), os.W_OK | os.X_OK)
    assert listing(tmp_path) == ["ro"] and listing(ro) == []


# --------------------------------------------------------------------------- folders made on writing

def test_writing_makes_the_missing_folders(tmp_path):
    target = tmp_path / "out" / "new" / "deeper" / "x.png"
    write_png(str(target), np.full((2, 3, 3), 0.5))
    assert read_png(str(target)).shape == (2, 3, 3)
    assert listing(target.parent) == ["x.png"]  # no temporary left
    mask = os.umask(0)
    os.umask(mask)
    assert os.stat(target.parent).st_mode & 0o777 == 0o777 & ~mask  # as os.makedirs (and Blender) make them


def test_a_failed_write_removes_the_folders_it_made(tmp_path):
    (tmp_path / "out").mkdir()

    def writer(tmp):
        with open(tmp, "wb") as f:
            f.write(b"half")
        raise OSError(28, "No space left on device")
    with pytest.raises(OutputError, match="No space left on device"):
        atomic_write(str(tmp_path / "out" / "new" / "deeper" / "x.exr"), writer)
    assert listing(tmp_path) == ["out"] and listing(tmp_path / "out") == []  # the existing folder stays


def test_a_folder_per_tile_and_object_made_and_discarded_with_its_set(tmp_path):
    pattern = paths.object_path(str(tmp_path / "maps" / "{object}" / "<UDIM>" / "n_{object}.png"), "Rock")
    assert pattern == str(tmp_path / "maps" / "Rock" / "<UDIM>" / "n_Rock.png")
    rgb = np.zeros((2, 2, 3))
    with pytest.raises(RuntimeError, match="tile 1003 failed"), StagedFiles() as staged:
        for n in (1001, 1002):
            write_png(paths.tile_path(pattern, n), rgb, staged=staged)
        assert sorted(temporaries_of(pattern)) == sorted(t for t, _ in staged.staged)
        assert len(temporaries_of(pattern)) == 2
        raise RuntimeError("tile 1003 failed")
    assert listing(tmp_path) == []  # the set failed: the folders it made went with it
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "keep.txt").write_text("mine")
    staged = StagedFiles()
    for n in (1001, 1002):
        write_png(paths.tile_path(pattern, n), rgb, staged=staged)
    staged.commit()
    assert listing(tmp_path / "maps" / "Rock") == ["1001", "1002"]
    assert listing(tmp_path / "maps" / "Rock" / "1002") == ["n_Rock.png"]
    assert temporaries_of(pattern) == [] and temporaries_of(str(tmp_path / "none" / "<UDIM>" / "x.png")) == []


def test_tokens_in_folder_names(tmp_path):
    pattern = os.path.join("out", "{object}_maps", "<UDIM>", "a_{object}.<UDIM>.exr")
    assert paths.has_object_token(pattern) and paths.has_udim_token(pattern)
    assert paths.has_udim_token(os.path.join("out", "<UDIM>", "a.exr"))
    assert not paths.has_object_token(os.path.join("out", "object", "a.exr"))
    assert paths.object_path(pattern, "a/b") == os.path.join("out", "a_b_maps", "<UDIM>", "a_a_b.<UDIM>.exr")
    assert paths.tile_path(pattern, 1012) == os.path.join("out", "{object}_maps", "1012", "a_{object}.1012.exr")
    assert paths.fixed_folder(pattern) == "out"
    assert paths.fixed_folder(os.path.join("out", "sub", "a_{object}.exr")) == os.path.join("out", "sub")
    assert paths.fixed_folder(os.path.join(os.sep, "<UDIM>", "a.exr")) == os.sep


def test_small_png_is_the_same_picture_in_a_smaller_file(tmp_path):
    """The per-row PNG filters (none, sub, up, average, Paeth) undone by a PNG reader give
    back the same pixels; a smooth picture compresses better with them."""
    import zlib as _zlib

    from displaced_normals.core.io.files import encode_png
    y, x = np.mgrid[0:300, 0:200] / 300.0
    rgb = np.stack([x, y, 0.5 + 0.5 * np.sin(8 * x + 5 * y)], axis=-1)
    plain, small = encode_png(rgb, bits=8), encode_png(rgb, bits=8, small=True)
    assert len(small) < len(plain)

    def decode(data):  # a minimal PNG reader that undoes every filter type
        pos, idat, w, h = 8, b"", 0, 0
        while pos < len(data):
            n = int.from_bytes(data[pos:pos + 4], "big")
            kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
            if kind == b"IHDR":
                w, h = int.from_bytes(body[:4], "big"), int.from_bytes(body[4:8], "big")
            elif kind == b"IDAT":
                idat += body
            pos += 12 + n
        raw = np.frombuffer(_zlib.decompress(idat), dtype=np.uint8).reshape(h, 1 + 3 * w)
        out = np.zeros((h, 3 * w), dtype=np.int32)
        for r in range(h):
            f, line = raw[r, 0], raw[r, 1:].astype(np.int32)
            up = out[r - 1] if r else np.zeros(3 * w, dtype=np.int32)
            row = np.zeros(3 * w, dtype=np.int32)
            for i in range(3 * w):
                a = row[i - 3] if i >= 3 else 0
                b = up[i]
                c = up[i - 3] if i >= 3 else 0
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                paeth = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                pred = [0, a, b, (a + b) // 2, paeth][f]
                row[i] = (line[i] + pred) & 0xFF
            out[r] = row
        return out.reshape(h, w, 3)[::-1]

    expected = np.rint(np.clip(rgb, 0, 1) * 255)
    got = decode(small)
    assert np.array_equal(got, expected)
    # and the core's own reader reads it back too
    path = tmp_path / "small.png"
    path.write_bytes(small)
    assert np.array_equal(np.rint(read_png(str(path)) * 255), expected)
