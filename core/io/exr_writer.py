"""Scanline OpenEXR files from numpy and zlib alone.

The fallback of :func:`core.io.files.write_exr` where the OpenEXR package is missing (an
installed extension on a platform without a bundled wheel). It writes what the OpenEXR
library writes for a single-part scanline image: version 2, the eight required header
attributes, the offset table, then one chunk per block of scanlines.

Channels are ``name -> (h, w)`` arrays in file order: row 0 is the top scanline, the first
in the file (y = 0 of the data window, lines stored in INCREASING_Y order). ``float32``
arrays are written as FLOAT, ``float16`` as HALF. All channels share one size and are
stored in the order EXR requires, sorted by name (byte-wise, as the library's channel
list is).

ZIP_COMPRESSION follows the library's ``ZipCompressor``: blocks of 16 scanlines, each
block's bytes split into the even and the odd bytes, a delta predictor over them, then
zlib; a block that would not shrink is stored as it is, as the library does.
"""

import os
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np

MAGIC = 20000630
VERSION = 2
LONG_NAMES = 0x400          # version flag: attribute or channel names longer than 31 bytes
SHORT_NAME_MAX = 31
LONG_NAME_MAX = 255

NO_COMPRESSION = 0
ZIP_COMPRESSION = 3
COMPRESSIONS = {"none": NO_COMPRESSION, "zip": ZIP_COMPRESSION}
LINES_PER_BLOCK = {NO_COMPRESSION: 1, ZIP_COMPRESSION: 16}
ZLIB_LEVEL = 4              # the library's default zip level
MAX_WORKERS = 8             # threads coding ZIP blocks

HALF = 1
FLOAT = 2
PIXEL_TYPES = {np.dtype(np.float16): HALF, np.dtype(np.float32): FLOAT}

INCREASING_Y = 0


def _attribute(name, kind, payload):
    return name.encode("ascii") + b"\0" + kind.encode("ascii") + b"\0" + struct.pack("<i", len(payload)) + payload


def _chlist(names, types):
    body = b"".join(n + b"\0" + struct.pack("<iB3xii", t, 0, 1, 1) for n, t in zip(names, types))
    return body + b"\0"


def _header(names, types, width, height, compression, strings=None):
    box = struct.pack("<iiii", 0, 0, width - 1, height - 1)
    attributes = [
        _attribute("channels", "chlist", _chlist(names, types)),
        _attribute("compression", "compression", struct.pack("<B", compression)),
        _attribute("dataWindow", "box2i", box),
        _attribute("displayWindow", "box2i", box),
        _attribute("lineOrder", "lineOrder", struct.pack("<B", INCREASING_Y)),
        _attribute("pixelAspectRatio", "float", struct.pack("<f", 1.0)),
        _attribute("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0)),
        _attribute("screenWindowWidth", "float", struct.pack("<f", 1.0)),
    ]
    # further string attributes, in the name order the library writes every attribute in
    named = {a.split(b"\0", 1)[0]: a for a in attributes}
    for key, text in (strings or {}).items():
        named[key.encode("ascii")] = _attribute(key, "string", text.encode("utf-8"))
    attributes = [named[k] for k in sorted(named)]
    longest = max([len(n) for n in names] + [len(k) for k in named])
    flags = LONG_NAMES if longest > SHORT_NAME_MAX else 0
    return struct.pack("<ii", MAGIC, VERSION | flags) + b"".join(attributes) + b"\0"


def read_strings(f):
    """The string attributes of a scanline EXR header, from a file open just past its magic
    number and version: dict of name -> str."""
    out = {}
    while True:
        name = _read_word(f)
        if not name:
            return out
        kind = _read_word(f)
        size = struct.unpack("<i", f.read(4))[0]
        payload = f.read(size)
        if kind == b"string":
            out[name.decode("ascii", "replace")] = payload.decode("utf-8", "replace")


def _read_word(f, limit=LONG_NAME_MAX + 1):
    word = bytearray()
    while len(word) <= limit:
        c = f.read(1)
        if c in (b"", b"\0"):
            if c == b"":
                raise ValueError("truncated EXR header")
            return bytes(word)
        word += c
    raise ValueError("EXR header name too long")


def _check_channels(channels, dtype=None):
    """The channels as (sorted encoded names, pixel types, 2-D arrays, w, h). The arrays are
    kept as given (views of any layout, converted a block at a time); ``dtype`` (float16 or
    float32) is the pixel type of every channel, from any float or bool data, or None: each
    channel's own dtype, which must then be float16 or float32."""
    if not channels:
        raise ValueError("an EXR file needs at least one channel")
    items = []
    for name, data in channels.items():
        if not isinstance(name, str) or not name or "\0" in name:
            raise ValueError(f"channel names must be non-empty strings without NUL, got {name!r}")
        encoded = name.encode("utf-8")
        if len(encoded) > LONG_NAME_MAX:
            raise ValueError(f"channel name longer than {LONG_NAME_MAX} bytes: {name!r}")
        data = np.asarray(data)
        kind = np.dtype(dtype) if dtype is not None else data.dtype
        if kind not in PIXEL_TYPES:
            raise ValueError(f"channel {name!r}: float16 or float32 expected, got {kind}")
        if data.ndim != 2 or 0 in data.shape:
            raise ValueError(f"channel {name!r}: a non-empty (h, w) array expected, got shape {data.shape}")
        items.append((encoded, PIXEL_TYPES[kind], data))
    items.sort(key=lambda item: item[0])
    shapes = {a.shape for _, _, a in items}
    if len(shapes) != 1:
        raise ValueError(f"all channels must have one size, got shapes {sorted(shapes)}")
    height, width = shapes.pop()
    return [n for n, _, _ in items], [t for _, t, _ in items], [a for _, _, a in items], width, height


def zip_block(raw):
    """EXR ZIP coding of one block's bytes: even bytes then odd bytes, delta predictor, zlib.

    Parameters
    ----------
    raw : (n,) uint8, the block's scanlines as stored uncompressed

    Returns the bytes to store: the compressed data, or ``raw`` itself when that is not smaller.
    """
    raw = np.ascontiguousarray(raw, dtype=np.uint8).reshape(-1)
    t = np.concatenate((raw[0::2], raw[1::2]))
    d = np.empty_like(t)
    d[:1] = t[:1]
    np.subtract(t[1:], t[:-1], out=d[1:])
    d[1:] += np.uint8(128)
    packed = zlib.compress(d.tobytes(), ZLIB_LEVEL)
    return packed if len(packed) < raw.size else raw.tobytes()


def write_channels(path, channels, compression="zip", strings=None, dtype=None):
    """Write ``channels`` as a single-part scanline EXR file at ``path``, a block of scanlines
    at a time (memory: a few blocks, whatever the image's size).

    Parameters
    ----------
    path : str
    channels : dict of name -> (h, w) array, row 0 the top scanline: float32 or float16, or
        any float or bool array (a view of any layout) with ``dtype``
    compression : "zip" (ZIP_COMPRESSION, 16 scanlines a block) or "none"
    strings : dict of name -> str, further string attributes of the header, or None
    dtype : float32 or float16, the pixel type of every channel, or None (each channel's own)
    """
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {sorted(COMPRESSIONS)}, got {compression!r}")
    code = COMPRESSIONS[compression]
    names, types, arrays, width, height = _check_channels(channels, dtype)
    stored = [np.dtype(np.float16 if t == HALF else np.float32).newbyteorder("<") for t in types]
    lines = LINES_PER_BLOCK[code]
    n_blocks = -(-height // lines)
    header = _header(names, types, width, height, code, strings)
    offsets = np.zeros(n_blocks, dtype="<u8")

    def encode(k):
        y0, y1 = k * lines, min((k + 1) * lines, height)
        # per scanline: every channel's row in turn, each row's values little-endian
        rows = [np.ascontiguousarray(a[y0:y1], dtype=t) for a, t in zip(arrays, stored)]
        block = np.concatenate([r.view(np.uint8) for r in rows], axis=1).reshape(-1)
        return y0, (zip_block(block) if code == ZIP_COMPRESSION else block.tobytes())

    workers = min(os.cpu_count() or 1, MAX_WORKERS) if code == ZIP_COMPRESSION else 1
    with open(path, "wb") as f, ThreadPoolExecutor(workers) as pool:
        f.write(header)
        f.write(offsets.tobytes())
        position = len(header) + offsets.nbytes
        # zlib and numpy release the GIL: blocks are coded in parallel, a window at a time
        # so that memory stays bounded, and written in order
        window = 4 * workers
        for start in range(0, n_blocks, window):
            for k, (y0, data) in enumerate(pool.map(encode, range(start, min(start + window, n_blocks))), start):
                f.write(struct.pack("<ii", y0, len(data)))
                f.write(data)
                offsets[k] = position
                position += 8 + len(data)
        f.seek(len(header))
        f.write(offsets.tobytes())
