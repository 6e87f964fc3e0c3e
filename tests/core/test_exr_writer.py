"""The numpy + zlib EXR writer (core/io/exr_writer.py), the fallback of write_exr without the
OpenEXR package: its files read back bit for bit by the OpenEXR library, for odd sizes and
partial blocks (Blender loading them: tests/blender/test_exr_blender.py)."""

import sys

import numpy as np
import pytest

from displaced_normals.core.io import exr_writer, files
from displaced_normals.core.io.files import OutputError, read_exr, write_exr

OpenEXR = pytest.importorskip("OpenEXR")

# (h, w): odd widths, a single texel, 17 rows (the last ZIP block holds one line), exact blocks
SIZES = [(5, 37), (1, 1), (17, 3), (16, 16), (33, 20)]
BITS = {np.float32: np.uint32, np.float16: np.uint16}


def channel_data(h, w, dtype, seed=0):
    """Smooth ramps (compressible) plus noise, infinities, NaN, -0 and a denormal."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    smooth = np.sin(x / 7.0) * np.cos(y / 5.0)
    data = {
        "displaced_normal.R": smooth,
        "displaced_normal.G": y / max(h - 1, 1),
        "displaced_normal.B": rng.standard_normal((h, w)) * 100,
        "coverage.Y": (rng.random((h, w)) < 0.5).astype(np.float64),
        "a_first.X": rng.random((h, w)),
    }
    data = {k: v.astype(dtype) for k, v in data.items()}
    special = np.array([np.inf, -np.inf, np.nan, -0.0, np.finfo(dtype).smallest_subnormal], dtype=dtype)
    flat = data["displaced_normal.B"].reshape(-1)
    flat[:min(flat.size, special.size)] = special[:flat.size]
    return data


def read_back(path):
    with OpenEXR.File(str(path), separate_channels=True) as f:
        channels = {k: np.array(v.pixels) for k, v in f.channels().items()}
    with OpenEXR.File(str(path)) as f:
        header = dict(f.header())  # the returned dict is emptied when the file closes
    return channels, header


def assert_same_bits(a, b):
    assert a.dtype == b.dtype and a.shape == b.shape
    np.testing.assert_array_equal(a.view(BITS[a.dtype.type]), b.view(BITS[b.dtype.type]))


@pytest.mark.parametrize("compression", ["zip", "none"])
@pytest.mark.parametrize("dtype", [np.float32, np.float16])
@pytest.mark.parametrize("h,w", SIZES)
def test_openexr_reads_back_every_bit(tmp_path, h, w, dtype, compression):
    data = channel_data(h, w, dtype)
    path = tmp_path / "t.exr"
    exr_writer.write_channels(str(path), data, compression=compression)
    channels, header = read_back(path)
    assert set(channels) == set(data)
    for name in data:
        assert_same_bits(channels[name], data[name])
    expected = OpenEXR.ZIP_COMPRESSION if compression == "zip" else OpenEXR.NO_COMPRESSION
    assert header["compression"] == expected
    assert header["type"] == OpenEXR.scanlineimage
    assert header["lineOrder"] == OpenEXR.INCREASING_Y
    for window in ("dataWindow", "displayWindow"):
        lo, hi = (np.asarray(v) for v in header[window])
        assert tuple(lo) == (0, 0) and tuple(hi) == (w - 1, h - 1)
    assert header["pixelAspectRatio"] == 1.0
    assert tuple(header["screenWindowCenter"]) == (0.0, 0.0)
    assert header["screenWindowWidth"] == 1.0


def test_channels_are_stored_sorted(tmp_path):
    data = channel_data(4, 3, np.float32)
    path = tmp_path / "t.exr"
    exr_writer.write_channels(str(path), dict(reversed(list(data.items()))))
    raw = path.read_bytes()
    chlist = raw[raw.index(b"chlist\0"):raw.index(b"compression\0")]
    positions = [chlist.index(name.encode() + b"\0") for name in sorted(data)]
    assert positions == sorted(positions)


def test_zip_compresses_flat_maps_and_matches_the_library(tmp_path):
    h, w = 64, 48
    y, x = np.mgrid[0:h, 0:w]
    # a map with flat areas and few distinct values, as baked maps with margins have
    smooth = {f"n.{c}": (np.round(np.sin(x / (9.0 + i)) * np.cos(y / 7.0) * 64) / 64).astype(np.float32)
              for i, c in enumerate("RGB")}
    ours = tmp_path / "ours.exr"
    theirs = tmp_path / "theirs.exr"
    exr_writer.write_channels(str(ours), smooth)
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                      dict(smooth)) as f:  # the library turns the dict's arrays into Channels
        f.write(str(theirs))
    raw_bytes = 3 * h * w * 4
    assert ours.stat().st_size < 0.5 * raw_bytes
    # the same coding as the library's, so nearly the same size (zlib versions may differ a little)
    assert abs(ours.stat().st_size - theirs.stat().st_size) < 0.05 * theirs.stat().st_size
    channels, _ = read_back(ours)
    for name in smooth:
        assert_same_bits(channels[name], smooth[name])


def test_long_channel_names(tmp_path):
    name = "a_very_long_layer_name_beyond_31_bytes.R"
    data = {name: np.arange(6, dtype=np.float32).reshape(2, 3)}
    path = tmp_path / "long.exr"
    exr_writer.write_channels(str(path), data)
    version = int.from_bytes(path.read_bytes()[4:8], "little")
    assert version == exr_writer.VERSION | exr_writer.LONG_NAMES
    channels, _ = read_back(path)
    assert_same_bits(channels[name], data[name])


@pytest.mark.parametrize("channels,message", [
    ({}, "at least one channel"),
    ({"R": np.zeros((2, 2))}, "float16 or float32"),
    ({"R": np.zeros((2, 2), np.float32), "G": np.zeros((2, 3), np.float32)}, "one size"),
    ({"R": np.zeros((0, 2), np.float32)}, "non-empty"),
    ({"R": np.zeros((2, 2, 3), np.float32)}, r"\(h, w\)"),
    ({"": np.zeros((2, 2), np.float32)}, "non-empty strings"),
])
def test_bad_channels_are_refused(tmp_path, channels, message):
    with pytest.raises(ValueError, match=message):
        exr_writer.write_channels(str(tmp_path / "bad.exr"), channels)
    with pytest.raises(ValueError, match="compression"):
        exr_writer.write_channels(str(tmp_path / "bad.exr"), {"R": np.zeros((1, 1), np.float32)}, compression="rle")


# --------------------------------------------------------------------------- files.write_exr

def maps(h, w, seed=0):
    rng = np.random.default_rng(seed)
    layers = {name: rng.random((h, w, 3)).astype(np.float32) * 2 - 1
              for name in ("displaced_normal", "normal", "geometric_displaced_normal")}
    return layers, rng.random((h, w)) < 0.5


@pytest.mark.parametrize("half", [False, True])
def test_write_exr_without_openexr_writes_the_same_file_contents(tmp_path, monkeypatch, half):
    layers, coverage = maps(17, 37)
    with_library = tmp_path / "library.exr"
    write_exr(str(with_library), layers, coverage, half=half)
    monkeypatch.setitem(sys.modules, "OpenEXR", None)  # import OpenEXR now raises ImportError
    fallback = tmp_path / "fallback.exr"
    write_exr(str(fallback), layers, coverage, half=half)
    monkeypatch.undo()
    a, header = read_back(with_library)
    b, header_b = read_back(fallback)
    assert set(a) == set(b) == {f"{n}.{c}" for n in layers for c in "RGB"} | {"coverage.Y"}
    for name in a:
        assert a[name].dtype == (np.float16 if half else np.float32)
        assert_same_bits(b[name], a[name])
    assert header_b["compression"] == OpenEXR.ZIP_COMPRESSION
    # row 0 of the arrays (v = 0) is the last scanline of the file
    np.testing.assert_array_equal(b["displaced_normal.G"][-1],
                                  layers["displaced_normal"][0, :, 1].astype(a["displaced_normal.G"].dtype))
    back = read_exr(str(fallback))
    for name, data in layers.items():
        np.testing.assert_array_equal(back[name], data.astype(np.float16 if half else np.float32).astype(np.float32))
    np.testing.assert_array_equal(back["coverage"][..., 0], coverage.astype(np.float32))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fallback.exr", "library.exr"]


def test_fallback_failure_leaves_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "maps.exr"
    path.write_bytes(b"old exr")

    def broken(tmp, channels, compression="zip", **options):
        with open(tmp, "wb") as f:
            f.write(b"partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setitem(sys.modules, "OpenEXR", None)
    monkeypatch.setattr(exr_writer, "write_channels", broken)
    with pytest.raises(OutputError, match="No space left"):
        files.write_exr(str(path), {"displaced_normal": np.zeros((2, 2, 3))})
    assert path.read_bytes() == b"old exr"
    assert [p.name for p in tmp_path.iterdir()] == ["maps.exr"]


def test_large_maps_are_streamed_with_the_same_contents(tmp_path, monkeypatch):
    """Above STREAM_EXR_BYTES the file is written a block at a time by the numpy writer, from
    views of the maps (no copy); it holds what the OpenEXR package writes."""
    pytest.importorskip("OpenEXR")
    rng = np.random.default_rng(4)
    layers = {"displaced_normal": rng.random((37, 23, 3)).astype(np.float32),
              "position": rng.random((37, 23, 3)).astype(np.float32) * 5 - 2}
    coverage = rng.random((37, 23)) < 0.7
    for half in (False, True):
        small, large = tmp_path / f"small{half}.exr", tmp_path / f"large{half}.exr"
        write_exr(str(small), layers, coverage, half=half)
        assert not files.streams_exr(23, 37, 7, half)
        monkeypatch.setattr(files, "STREAM_EXR_BYTES", 0)
        assert files.streams_exr(23, 37, 7, half)
        write_exr(str(large), layers, coverage, half=half)
        monkeypatch.undo()
        a, b = read_exr(str(small)), read_exr(str(large))
        assert a.keys() == b.keys()
        for name in a:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
