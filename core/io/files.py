"""Map files: multi-layer EXR (OpenEXR package, or core/io/exr_writer.py without it), 16-bit PNG.

Maps are ``(h, w, 3)`` arrays with row 0 at the bottom (v = 0); files store the top row
first, so rows are flipped on the way out. Every file is written to a hidden temporary name
beside the target and moved into place with :func:`os.replace`, so a failed or interrupted
write leaves either the old file or the complete new one, and no temporary behind.
"""

import os
import struct
import tempfile
import zlib

import numpy as np

from ..errors import OutputError

EXTENSIONS = (".exr", ".png")


def _default_mode():
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


_FILE_MODE = _default_mode()


def check_output_path(path):
    """Refuse an output path before any baking: a bad extension, a folder that cannot be
    written, or made. A missing folder is made (with its parents) when the file is written,
    as Blender's render output does: here its first existing ancestor must be a folder this
    process may write in. Of a folder whose name holds ``{object}`` or ``<UDIM>`` (one per
    object or tile) the fixed part above it is checked. Nothing is created.

    Returns the absolute path.
    """
    from .paths import fixed_folder
    path = os.path.abspath(os.path.expanduser(str(path)))
    ext = os.path.splitext(path)[1].lower()
    if ext not in EXTENSIONS:
        raise OutputError(f"unsupported output type '{ext or path}': use .exr or .png")
    folder = fixed_folder(path)
    existing = _first_existing(folder)
    if not os.path.isdir(existing):
        what = "a file" if os.path.lexists(existing) else "missing"
        raise OutputError(f"cannot make the output folder {os.path.dirname(path)}: {existing} is {what}")
    if not os.access(existing, os.W_OK | os.X_OK):
        if existing == os.path.dirname(path):
            raise OutputError(f"the output folder is not writable: {existing}")
        raise OutputError(f"cannot make the output folder {os.path.dirname(path)}: {existing} is not writable")
    if os.path.isdir(path):
        raise OutputError(f"the output path is a folder: {path}")
    return path


def _first_existing(folder):
    """``folder`` or its nearest ancestor that exists (a file, a folder or a dangling link)."""
    while not os.path.lexists(folder):
        parent = os.path.dirname(folder)
        if parent == folder:
            break
        folder = parent
    return folder


def make_folders(folder):
    """Make ``folder`` and its missing parents; returns the folders made, the top one first.
    Refuses (OutputError) a folder that cannot be made."""
    missing = []
    probe = os.path.abspath(folder)
    while not os.path.isdir(probe):
        missing.append(probe)
        parent = os.path.dirname(probe)
        if parent == probe:
            break
        probe = parent
    if not missing:
        return []
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot make the output folder {folder}: {exc.strerror or exc}") from None
    return missing[::-1]


def remove_folders(made):
    """Remove the folders :func:`make_folders` made (``made``, the top one first) that are
    still empty, the deepest first."""
    for folder in reversed(made):
        try:
            os.rmdir(folder)
        except OSError:
            pass


def atomic_write(path, write):
    """Call ``write(tmp_path)`` then move the temporary file onto ``path``.

    The temporary file sits in the same folder (so the move is atomic) and keeps the
    target's extension. On any failure it is removed and the target is left untouched.
    """
    staged = StagedFiles()
    staged.write(path, write)
    staged.commit()


class StagedFiles:
    """Files written to temporaries beside their targets and moved in together by
    :meth:`commit` (a UDIM tile set: a failure before the commit leaves the old set whole).
    A target's missing folders are made when its temporary is written. :meth:`discard`
    removes the temporaries, and the folders made for them (when empty); as a context
    manager, leaving by an exception discards them."""

    def __init__(self):
        self.staged = []  # (temporary, target)
        self.made = []  # folders made for the temporaries, the top ones first

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if kind is not None:
            self.discard()
        return False

    @property
    def targets(self):
        return [path for _, path in self.staged]

    def write(self, path, write):
        """Call ``write(tmp_path)`` for a temporary beside ``path``, kept until the commit."""
        path = os.path.abspath(path)
        folder, name = os.path.split(path)
        ext = os.path.splitext(name)[1]
        made = []
        try:
            for attempt in range(2):
                made += make_folders(folder)
                try:
                    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=f".tmp{ext}", dir=folder)
                    break
                except FileNotFoundError:
                    # another process removed the folder it had made (its bake failed): make it again
                    if attempt:
                        raise
            os.close(fd)
        except OSError as exc:
            remove_folders(made)
            if isinstance(exc, OutputError):
                raise
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
        try:
            write(tmp)
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        except BaseException as exc:
            _remove(tmp)
            remove_folders(made)
            if isinstance(exc, OSError) and not isinstance(exc, OutputError):
                raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
            if type(exc) is RuntimeError and tmp in str(exc):
                # the OpenEXR library reports a failed write (disk full, file too large) as
                # RuntimeError('Failed to write ... file "<tmp>". No space left on device.')
                raise OutputError(f"cannot write {path}: {_library_reason(exc, tmp, path)}") from None
            raise
        self.staged.append((tmp, path))
        self.made += made

    def commit(self):
        """Move every temporary onto its target (keeping an existing target's permissions)."""
        try:
            while self.staged:
                tmp, path = self.staged[0]
                try:
                    mode = os.stat(path).st_mode & 0o777
                except OSError:
                    mode = _FILE_MODE
                os.chmod(tmp, mode)
                os.replace(tmp, path)
                self.staged.pop(0)
            self.made = []
        except OSError as exc:
            self.discard()
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
        finally:
            if self.staged:
                self.discard()

    def discard(self):
        """Remove the temporaries not yet moved in, then the folders made for them that
        are left empty."""
        for tmp, _ in self.staged:
            _remove(tmp)
        self.staged = []
        remove_folders(self.made)
        self.made = []


def _remove(path):
    try:
        os.unlink(path)
    except OSError:
        pass


def temporaries_of(path):
    """Temporaries of ``path`` that a killed writer left behind (named as :class:`StagedFiles`
    names them): of every tile's file for a ``<UDIM>`` pattern (in the file's name or a
    folder's). An empty list where the folder does not exist."""
    import glob

    from .paths import UDIM_TOKEN

    def pattern(text):
        return glob.escape(text).replace(glob.escape(UDIM_TOKEN), "[0-9]" * 4)
    folder, name = os.path.split(os.path.abspath(path))
    ext = os.path.splitext(name)[1]
    return glob.glob(os.path.join(pattern(folder), f".{pattern(name)}.*.tmp{glob.escape(ext)}"))


def _library_reason(exc, tmp, path):
    """The system's reason at the end of a library's message about ``tmp``, else the
    message with ``path`` for ``tmp``."""
    text = " ".join(str(exc).split())
    head, sep, reason = text.rpartition('". ')
    if sep and tmp in head and reason.strip(" ."):
        return reason.strip(" .")
    return text.replace(tmp, path)


def _rows_top_first(a):
    return np.ascontiguousarray(a[::-1])


FINGERPRINT_EXR = "displacedNormalsFingerprint"
FINGERPRINT_PNG = b"DisplacedNormalsFingerprint"
# the tEXt chunk of a PNG map of values (height, displacement...): the range of its encoding
RANGE_PNG = b"DisplacedNormalsRange"


def write_exr(path, layers, coverage=None, half=False, fingerprint="", staged=None):
    """Write maps as layers of one EXR file: channels ``<name>.R``, ``.G``, ``.B`` (plain
    ``R``, ``G``, ``B`` for the name ``""``: a single-layer image), or ``<name>.Y`` for a map
    of one channel.

    Parameters
    ----------
    path : str
    layers : dict of name -> (h, w, 3) or (h, w, 1) float array
    coverage : (h, w) bool or float or None, written as the single channel ``coverage.Y`` (1 or 0,
        or the covered fraction of a texel's sub-samples)
    half : bool, 16-bit half floats instead of 32-bit floats
    fingerprint : str, recorded as the header's string attribute ``FINGERPRINT_EXR`` (if not empty)
    staged : StagedFiles or None, to write to a temporary moved in by its commit (else atomically now)

    Written with the OpenEXR package where it is installed and the image is small, otherwise
    with :mod:`core.io.exr_writer` (numpy and zlib), which writes a block of scanlines at a time
    (the package takes every channel whole: a copy of the maps); ZIP-compressed either way,
    the same file contents.
    """
    try:
        import OpenEXR
    except ImportError:
        OpenEXR = None
    dtype = np.float16 if half else np.float32
    # views, the top row first: no copy of a map is made here
    channels = {}
    for name, data in layers.items():
        data = np.asarray(data)[::-1]
        for i, c in enumerate("RGB" if data.shape[-1] == 3 else "Y"):
            channels[f"{name}.{c}" if name else c] = data[..., i]
    if coverage is not None:
        channels["coverage.Y"] = np.asarray(coverage)[::-1]
    strings = {FINGERPRINT_EXR: str(fingerprint)} if fingerprint else {}
    if OpenEXR is None or streams_exr(*next(iter(channels.values())).shape[::-1], len(channels), half):
        from . import exr_writer

        def write(tmp):
            extra = {"strings": strings} if strings else {}
            exr_writer.write_channels(tmp, channels, compression="zip", dtype=dtype, **extra)
    else:
        channels = {k: np.ascontiguousarray(v, dtype=dtype) for k, v in channels.items()}
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, **strings}

        def write(tmp):
            with OpenEXR.File(header, channels) as f:
                f.write(tmp)

    staged.write(path, write) if staged is not None else atomic_write(path, write)


def read_exr(path):
    """Read an EXR written by :func:`write_exr`; returns dict of layer name -> (h, w, k) float32,
    rows bottom first."""
    import OpenEXR
    with OpenEXR.File(path, separate_channels=True) as f:
        channels = {k: np.array(v.pixels) for k, v in f.channels().items()}
    layers = {}
    for key in sorted(channels):
        name, _, comp = key.rpartition(".")
        layers.setdefault(name, {})[comp] = channels[key]
    out = {}
    for name, comps in layers.items():
        order = [c for c in "RGBAY" if c in comps] or sorted(comps)
        out[name] = np.stack([comps[c] for c in order], axis=-1)[::-1].astype(np.float32)
    return out


# rows encoded at a time: memory stays a few megabytes whatever the map's size
_PNG_ROWS = 128


def _png_chunk(kind, payload):
    body = kind + payload
    return struct.pack(">I", len(payload)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)


def _png_filter(rows, above, step):
    """PNG rows with, per row, the filter (none, sub, up, average, Paeth) that leaves the
    smallest sum. rows : (n, k) uint8, above : (k,) uint8 (the row before, zeros at the top),
    step : bytes per pixel. Returns (n, 1 + k) uint8, the filter type first."""
    x = rows.astype(np.int16)
    b = np.vstack([above[None, :].astype(np.int16), x[:-1]])
    a = np.zeros_like(x)
    a[:, step:] = x[:, :-step]
    c = np.zeros_like(x)
    c[:, step:] = b[:, :-step]
    p = a + b - c
    pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
    paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
    candidates = np.stack([x, x - a, x - b, x - (a + b) // 2, x - paeth]) & 0xFF
    cost = np.minimum(candidates, 256 - candidates).sum(axis=2)
    best = cost.argmin(axis=0)
    out = np.empty((x.shape[0], 1 + x.shape[1]), dtype=np.uint8)
    out[:, 0] = best
    out[:, 1:] = candidates[best, np.arange(x.shape[0])]
    return out


def _png_pieces(rgb, bits, small=False, fingerprint="", texts=None):
    """The bytes of an RGB PNG of ``rgb`` (a grey one of an (h, w, 1) array), piece by piece (the
    image data a block of rows at a time, each compressed piece its own IDAT chunk). ``small``
    picks each row's PNG filter and compresses harder: smaller files, more time (for pictures,
    not for maps). ``texts``: more tEXt chunks, key (bytes) -> text."""
    if bits not in (8, 16):
        raise ValueError("bits must be 8 or 16")
    rgb = np.asarray(rgb)
    h, w = rgb.shape[:2]
    grey = rgb.ndim == 3 and rgb.shape[2] == 1
    channels = 1 if grey else 3
    yield b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, bits, 0 if grey else 2,
                                                                   0, 0, 0))
    if fingerprint:
        yield _png_chunk(b"tEXt", FINGERPRINT_PNG + b"\0" + str(fingerprint).encode("latin-1"))
    for key, text in (texts or {}).items():
        yield _png_chunk(b"tEXt", key + b"\0" + str(text).encode("latin-1"))
    scale, kind = (65535.0, ">u2") if bits == 16 else (255.0, np.uint8)
    z = zlib.compressobj(9 if small else 6)
    above = None
    for top in range(0, h, _PNG_ROWS):
        # file row `top` is array row h - 1 - top: the file stores the image's top row first
        block = rgb[h - 1 - top::-1][:_PNG_ROWS]
        values = np.rint(np.clip(np.asarray(block, dtype=np.float32), 0.0, 1.0) * np.float32(scale))
        data = values.astype(kind).reshape(block.shape[0], -1).view(np.uint8)
        if small:
            raw = _png_filter(data, data[0] * 0 if above is None else above, channels * bits // 8)
            above = data[-1]
        else:
            raw = np.zeros((block.shape[0], 1 + data.shape[1]), dtype=np.uint8)  # filter 0 per row
            raw[:, 1:] = data
        piece = z.compress(raw.tobytes())
        if piece:
            yield _png_chunk(b"IDAT", piece)
    yield _png_chunk(b"IDAT", z.flush()) + _png_chunk(b"IEND", b"")


def encode_png(rgb, bits=16, small=False):
    """Bytes of an RGB PNG of ``rgb`` ((h, w, 3) floats in [0, 1], row 0 at the bottom),
    16 or 8 bits per channel."""
    return b"".join(_png_pieces(rgb, bits, small))


def write_png(path, rgb, bits=16, small=False, fingerprint="", staged=None, texts=None):
    """Write one map as an RGB PNG (grey for an (h, w, 1) array) of 16 (maps) or 8 (pictures)
    bits per channel, atomically, a block of rows at a time; ``small``: per-row filters and
    harder compression, for pictures. ``fingerprint`` (ASCII) is recorded in a ``tEXt`` chunk
    ``FINGERPRINT_PNG``, ``texts`` (key bytes -> text) in more; ``staged`` as for
    :func:`write_exr`."""
    if bits not in (8, 16):
        raise ValueError("bits must be 8 or 16")

    def write(tmp):
        with open(tmp, "wb") as f:
            for piece in _png_pieces(rgb, bits, small, fingerprint, texts):
                f.write(piece)

    staged.write(path, write) if staged is not None else atomic_write(path, write)


def value_range(values):
    """The range of a map of values in a PNG: its largest magnitude (1 for a map of zeros, or
    where no value is finite)."""
    values = np.asarray(values)
    finite = values[np.isfinite(values)]
    largest = float(np.abs(finite).max()) if finite.size else 0.0
    return largest if largest > 0 else 1.0


def encode_values(values, value_range):
    """A map of values as PNG colours: ``0.5 + value / (2 range)`` (float32, in [0, 1] for values
    within the range), so that Blender's Displacement node with Midlevel 0.5 and Scale
    ``2 range`` (its Vector Displacement node: each component) gives the value back."""
    return (0.5 + np.asarray(values, dtype=np.float64) / (2.0 * value_range)).astype(np.float32)


def write_value_png(path, values, fingerprint="", staged=None):
    """Write a map of values (height, displacement...: (h, w, 1) as 16-bit grey, (h, w, 3) as
    16-bit RGB) as :func:`encode_values` encodes it, with its range in a ``tEXt`` chunk
    ``RANGE_PNG``; returns the range."""
    scale = value_range(values)
    write_png(path, encode_values(values, scale), fingerprint=fingerprint, staged=staged,
              texts={RANGE_PNG: repr(scale)})
    return scale


def read_value_range(path):
    """The range recorded in a PNG map of values (float), or None."""
    try:
        with open(path, "rb") as f:
            if f.read(8) != b"\x89PNG\r\n\x1a\n":
                return None
            text = _png_text(f).get(RANGE_PNG)
    except (OSError, ValueError, struct.error):
        return None
    return None if text is None else float(text)


def read_fingerprint(path):
    """The fingerprint recorded in an EXR or PNG file written here, or "" (none, or not such
    a file)."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
            if head[:4] == struct.pack("<i", 20000630):
                from .exr_writer import read_strings
                return read_strings(f).get(FINGERPRINT_EXR, "")
            if head == b"\x89PNG\r\n\x1a\n":
                return _png_text(f).get(FINGERPRINT_PNG, "")
    except (OSError, ValueError, struct.error):
        return ""
    return ""


def _png_text(f):
    """The tEXt chunks before the image data of a PNG file open after its signature."""
    out = {}
    while True:
        size, kind = struct.unpack(">I4s", f.read(8))
        if kind in (b"IDAT", b"IEND"):
            return out
        body = f.read(size)
        f.read(4)
        if kind == b"tEXt" and b"\0" in body:
            key, _, text = body.partition(b"\0")
            out[key] = text.decode("latin-1")


# channel bytes above which EXR files are written a block of scanlines at a time
STREAM_EXR_BYTES = 256 << 20


def streams_exr(width, height, channels, half=False):
    """Whether :func:`write_exr` writes this image a block at a time (a large image)."""
    return width * height * channels * (2 if half else 4) > STREAM_EXR_BYTES


def exr_bytes(width, height, channels, half=False):
    """Memory :func:`write_exr` needs besides the maps themselves: for a small image, a
    contiguous copy of every channel and about as much again for the library's compressed
    blocks; a large one is written a block at a time (a few megabytes)."""
    if streams_exr(width, height, channels, half):
        return 64 << 20
    return 2 * width * height * channels * (2 if half else 4)


def read_png(path):
    """Read an RGB or grey PNG as :func:`write_png` writes it (8 or 16 bits, any row filter, not
    interlaced); returns (h, w, 3) (grey: (h, w, 1)) float64 in [0, 1], row 0 at the bottom."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path} is not a PNG file")
    pos, idat, header = 8, [], None
    while pos + 8 <= len(data):
        n = struct.unpack(">I", data[pos:pos + 4])[0]
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body[:13])
        elif kind == b"IDAT":
            idat.append(body)
        pos += 12 + n
    if header is None:
        raise ValueError(f"{path} has no PNG header")
    w, h, bits, colour, _, _, interlace = header
    if colour not in (0, 2) or bits not in (8, 16) or interlace:
        raise ValueError(f"{path}: only non-interlaced 8- or 16-bit RGB or grey PNG files can be read")
    channels = 3 if colour == 2 else 1
    step = channels * bits // 8
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), dtype=np.uint8).reshape(h, 1 + w * step)
    rows = _png_unfilter(raw, step)
    kind = ">u2" if bits == 16 else np.uint8
    px = rows.view(kind).reshape(h, w, channels).astype(np.float64) / (2 ** bits - 1)
    return px[::-1]


def _png_unfilter(raw, step):
    """Undo the PNG row filters. raw : (h, 1 + k) uint8, the filter type first; step : bytes
    per pixel. Returns (h, k) uint8."""
    h, k = raw.shape[0], raw.shape[1] - 1
    out = np.zeros((h, k), dtype=np.uint8)
    above = np.zeros(k, dtype=np.int32)
    for r in range(h):
        kind, line = int(raw[r, 0]), raw[r, 1:].astype(np.int32)
        if kind == 0:
            row = line
        elif kind == 1:  # sub: a running sum per byte of the pixel
            row = line.reshape(-1, step).cumsum(axis=0).ravel()
        elif kind == 2:
            row = line + above
        elif kind in (3, 4):
            row = _png_unfilter_serial(line, above, step, kind)
        else:
            raise ValueError(f"unknown PNG filter type {kind}")
        out[r] = row & 0xFF
        above = out[r].astype(np.int32)
    return out


def _png_unfilter_serial(line, above, step, kind):
    """The average (3) and Paeth (4) filters, pixel after pixel (each needs its left one)."""
    row = np.zeros_like(line)
    for i in range(0, line.size, step):
        a = row[i - step:i] if i else np.zeros(step, dtype=np.int32)
        b = above[i:i + step]
        if kind == 3:
            pred = (a + b) // 2
        else:
            c = above[i - step:i] if i else np.zeros(step, dtype=np.int32)
            p = a + b - c
            pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
            pred = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
        row[i:i + step] = (line[i:i + step] + pred) & 0xFF
    return row
