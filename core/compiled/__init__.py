"""The optional compiled path: numba, when its wheels are installed (the extension's zip bundles
them per platform), else the numpy path. Both give the same maps (within 1e-5 in the encoded
colour; tests/core/test_accel.py).

numba is imported on the first bake that asks for it, not when the extension registers
(importing it takes about a second). Its kernels are compiled on first use and cached on disk
(``cache=True``: beside the module, or numba's own cache folder where that is read-only); the
time spent importing and compiling is reported as the bake's ``compile`` stage. An expression's
kernels are emitted as a module into the user's cache folder (:func:`cache_folder`) and cached
by numba from there, so a later session reads them instead of compiling them again.

``DNB_ACCEL=numpy`` in the environment forces the numpy path.

The first bake after installing (numba's cache of this copy of the code empty) takes the
numpy path, with the same maps, instead of compiling for seconds without a word: whether the
cache is warm is told without importing numba (:mod:`core.compiled.warm_up`), and the kernels
are compiled into it by a process of their own (:func:`start_warm_up`: the interface starts
it, background mode never does) or, with ``DNB_ACCEL=numba``, by the bake itself. A cache warmed
for the bake's kernels but not the set-up's gives the compiled path with numpy's set-up.

Each bake asks :func:`decide` which path it takes (the one place it is decided) and hands the
:class:`Kernels` it gets to every stage. The answer is recorded: :func:`paths_taken` lists them
since :func:`reset`, which also forgets the loaded kernels, so that the next bake decides as in a
fresh process (the tests reset between modules and check the path a test means to cover).
"""

import hashlib
import os
import sys
import threading
import time

from . import warm_up

_lock = threading.Lock()
_state = {}
# the path of every bake since the last reset(), in the order they were decided
_taken = []


def mode():
    """``DNB_ACCEL``: 'numpy' (the numpy path), 'numba' (the compiled path, compiling what numba's
    cache lacks in the bake) or 'auto' (anything else: the compiled path once numba's cache holds
    the kernels)."""
    value = os.environ.get("DNB_ACCEL", "").strip().lower()
    return value if value in ("numpy", "numba") else "auto"


def _load():
    """(numba module or None, reason text); imported once per process."""
    with _lock:
        if "numba" not in _state:
            if mode() == "numpy":
                _state["numba"], _state["reason"] = None, "DNB_ACCEL=numpy"
            else:
                t0 = time.perf_counter()
                try:
                    import numba
                except ImportError:
                    _state["numba"], _state["reason"] = None, "numba is not installed"
                except Exception as exc:  # noqa: BLE001 - a broken install falls back to numpy
                    _state["numba"], _state["reason"] = None, f"numba failed to import: {exc}"
                else:
                    _state["numba"], _state["reason"] = numba, f"numba {numba.__version__}"
                    _state["import_seconds"] = time.perf_counter() - t0
        return _state["numba"], _state["reason"]


def available():
    """True when the numba path can run."""
    return _load()[0] is not None


def path():
    """The path bakes take where numba's cache holds the kernels: 'numba' or 'numpy'."""
    return "numba" if available() else "numpy"


def describe():
    """Which path bakes take, for a summary: 'numba X.Y' or 'numpy (why)'."""
    numba, reason = _load()
    return reason if numba is not None else f"numpy ({reason})"


def why_numpy(texels=None):
    """Why a bake of ``texels`` takes the numpy path: numba's absence, DNB_ACCEL, a test's
    numpy_path, or a small bake before the kernels were loaded."""
    if _state.get("forced"):
        return "the numpy path was asked for"
    if "numba" in _state and _state["numba"] is None:
        return _state["reason"]
    if texels is not None and texels < LOAD_FROM and "kernels" not in _state:
        return "a small bake: numba is loaded by bakes of 512 x 512 texels or more"
    if cold():
        log = warm_up.failed(cache_root())
        if log is not None:
            return f"numba's kernels could not be compiled in the background (see {log})"
        return COLD + (WARMING if warm_up.running() else ": DNB_ACCEL=numba compiles them in the bake")
    numba, reason = _load()
    return reason if numba is None else "the numpy path was asked for"


# why the first bake after installing takes the numpy path (why_numpy), and its compiled set-up
COLD = "numba's kernels are not compiled yet, the first bake after installing"
SETUP_COLD = " (the set-up by numpy: numba's set-up kernels are not compiled yet)"
WARMING = ": a background process is compiling them"


def cache_root():
    """The extension's folder in the user's cache folder: ``DNB_CACHE_DIR``, else
    ``displaced_normals`` under XDG_CACHE_HOME or ~/.cache, ~/Library/Caches, %LOCALAPPDATA%."""
    folder = os.environ.get("DNB_CACHE_DIR", "").strip()
    if folder:
        return folder
    if sys.platform == "win32":
        root = os.environ.get("LOCALAPPDATA") or os.path.expanduser("~\\AppData\\Local")
    elif sys.platform == "darwin":
        root = os.path.expanduser("~/Library/Caches")
    else:
        root = os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
    return os.path.join(root, "displaced_normals")


def cold(part="bake"):
    """True where a bake would find numba's cache without ``part``'s kernels ('bake', or
    'setup': core.compiled.setup), none being loaded, and would take the numpy path (numpy's
    set-up) rather than compile them: numba is installed, DNB_ACCEL is neither numpy nor numba,
    and no process has recorded them in the cache (core.compiled.warm_up). Told without
    importing numba."""
    if ("kernels" if part == "bake" else "setup") in _state or mode() != "auto":
        return False
    if "numba" in _state and _state["numba"] is None:
        return False
    return warm_up.numba_version() is not None and not warm_up.is_warm(part, cache_root())


def compiles(texels):
    """True where a bake of ``texels`` sub-samples will compile the bake's kernels (numba's cache
    lacks them and DNB_ACCEL=numba asks for the compiled path)."""
    return texels >= LOAD_FROM and _compiling("bake")


def _compiling(part):
    """True where loading ``part``'s kernels ('bake' or 'setup') will compile them: DNB_ACCEL=numba
    and numba's cache without them (as recorded), none loaded, no numpy_path in force."""
    if ("kernels" if part == "bake" else "setup") in _state or mode() != "numba" or _state.get("forced"):
        return False
    return warm_up.numba_version() is not None and not warm_up.is_warm(part, cache_root())


def announce(say):
    """``say(part)`` is called (on the bake's set-up thread) before a bake compiles ``part``'s
    kernels, 'bake' or 'setup' (:func:`compiles`), or an expression's never compiled on this
    machine ('expression'): a front end without a progress bar says so, as the bake's progress
    stops while they compile. None: say nothing."""
    _state["announce"] = say


def _announce(part):
    say = _state.get("announce")
    if say is not None:
        say(part)


def start_warm_up():
    """Start the background warm-up where numba's cache lacks the kernels (the bake's or the
    set-up's; core.compiled.warm_up.start, at most once per install): the interface does at a
    bake, never background mode (blender -b, the bpy module, farm jobs) nor the tests, unless
    asked. Returns the process or None."""
    if mode() != "auto" or not (cold("bake") or cold("setup")):
        return None
    return warm_up.start(cache_root(), __name__.rsplit(".", 2)[0])


def _warm(k):
    """Call every kernel once on tiny inputs of the bake's types and layouts: compiles them (or
    reads numba's cache) before the bake's threads need them."""
    import numpy as np
    f32, f64 = np.float32, np.float64
    tri = np.zeros((3, 3), np.int32)
    bary = np.zeros((3, 3, 3), f64)
    bary32 = np.zeros((3, 3, 3), f32)
    corners32, corners64, tangents = np.zeros((1, 3, 3), f32), np.zeros((1, 3, 3), f64), np.zeros((1, 3, 4), f32)
    none32, none64 = np.zeros((0, 0, 0), f32), np.zeros((0, 0, 0), f64)
    chans32, chans64 = np.zeros((3, 3, 3), f32), np.zeros((3, 3, 3), f64)
    for positions, frames in ((corners64, (tangents, corners32)), (none64, (none32, none32))):
        k.raster_tile(np.zeros((3, 1, 3), np.int64), np.zeros((3, 1), np.int64), np.ones(1, np.int64),
                      np.zeros((1, 4), np.int64), np.zeros(1, np.int64), 0, 0, 3, 3, 0, 0, corners32, positions,
                      *frames, np.zeros(1, np.int32), np.zeros(1, f32), np.full((3, 3), -1, np.int32), bary.copy(),
                      bary32.copy(), chans32.copy(), chans32.copy(), chans64.copy(), np.zeros((3, 3), np.int32),
                      np.zeros((3, 3), f32), np.zeros((4, 3, 3), f32), chans32.copy())
    k.rasterize_pairs(np.zeros((3, 1, 3), np.int64), np.zeros((3, 1), np.int64), np.ones(1, np.int64),
                      np.zeros((1, 4), np.int64), np.zeros(1, np.int64), 0, 0, 3, 3)
    covered = tri >= 0
    k.gather(covered, tri.astype(np.intp), bary, chans64, chans32, 0, 0, 3, 3, np.zeros(9, np.intp),
             *(np.zeros((9, c)) for c in (3, 3, 3, 2)))
    g = np.zeros((3, 1, 1), f32)
    k.fans(chans64, chans64, np.zeros((3, 3), f32), np.zeros((1, 1), f32), g.copy(), g, g.copy())
    g3 = np.zeros((1, 3))
    k.composite(covered, np.full((3, 3), -1, np.intp), 0, 0, chans64, chans64, chans32, tri.astype(np.intp),
                np.zeros(1, f32), g3, g3, g3.astype(f32), np.zeros(1, f32), np.zeros(3), chans64.copy(), chans64.copy(),
                np.zeros((3, 3), f32), np.zeros((1, 1), f32), np.zeros((3, 1, 1), f32))
    i32 = np.zeros((3, 3), np.int32)
    k.margin_sources(i32, i32, i32, 1, covered, np.zeros(9, np.intp), *(np.zeros(9, np.int32) for _ in range(3)))
    k.column_pass(covered, 1, i32, i32.copy(), i32.copy())
    idx = np.zeros(1, np.intp)
    for m in (np.zeros((3, 3, 4), f32)[..., :3], np.zeros((3, 3, 3), f32)):
        k.copy_texels(idx, idx, idx, idx, m)
    out = np.zeros((3, 3, 4), f32)[..., :3]
    for frames in ((chans32, np.zeros((4, 3, 3), f32), chans32), (chans32, np.zeros((4, 3, 3), f32), none32)):
        k.encode(chans32, chans32, chans32, covered, *frames, True, False, out, 0, 0)
    for bitangent in (chans32, none32):
        for flag in (False, True):
            k.paper_tile(chans64, chans64, np.zeros(3, f64), np.zeros((3, 3), f32), np.zeros((3, 3), np.int32), 1,
                         np.zeros((3, 3), f32), chans32, chans32, np.zeros((4, 3, 3), f32), bitangent, flag, flag, out,
                         0, 0, 1, 1)
    _warm_smooth(k)


def _warm_smooth(k):
    """:func:`_warm` for the smooth method's kernels (core.compiled.surface), with the layouts
    core.smooth and core.curvature pass."""
    import numpy as np

    from .. import smooth
    from ..raster import RasterSetup
    from ..soup import TriangleSoup
    positions = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.1], [0.0, 1.0, 0.1], [1.0, 1.0, 0.0]])
    normals = positions + [0.0, 0.0, 1.0]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    uvs = positions[:, :2] * 0.8 + 0.1
    soup = TriangleSoup.from_indexed(positions, np.array([[0, 1, 2], [1, 3, 2]]), uvs, normals)
    surface = smooth.SmoothSurface(soup, RasterSetup(soup.uvs, 4, 4, kernels=Kernels(k)))
    tri, bary, uv = np.zeros(1, np.intp), np.full((1, 3), 1.0 / 3.0), np.full((1, 2), 0.5)
    smooth._frames(surface, tri, bary)
    for step in (None, smooth.STEPS["float32"]):
        smooth.make_stencil(surface, soup, tri, bary, uv, (4, 4), step)
    differences, good = np.empty((2, 9, 1)), np.empty((2, 1), dtype=bool)
    k.neighbour_differences(np.zeros((11, 1)), np.zeros(1, np.intp), np.zeros(1, np.intp), (1, 1), smooth.NEIGHBOURS,
                            True, smooth.NEIGHBOUR_BEND, smooth.NEIGHBOUR_UV, smooth.NEIGHBOUR_ANGLE,
                            smooth.CONVERGENCE, np.array(smooth.SIXTH_ORDER), np.array(smooth.FOURTH_ORDER),
                            differences, good)
    v3, n3 = np.zeros((3, 1)), np.zeros((1, 3))
    for heights in (np.zeros(0), np.zeros(1)):  # an offset source and a height source
        k.neighbour_rates(np.zeros((2, 9, 1)), np.ones(1, dtype=bool), v3, v3, v3.copy(), n3, n3, np.ones((2, 1)),
                          heights, 1, 0.0, 0.0, smooth.NEIGHBOUR_ANGLE, smooth.DEGENERATE, v3.copy(), v3.copy(),
                          v3.copy(), v3.copy(), np.empty(1, dtype=bool))
    from .. import smooth_curvature
    from ..expression import compile_expression
    for text in ("0.01 * Px", "0, 0, 0.01 * Px"):  # a height and an offset
        smooth_curvature.mean_curvature(surface, tri, bary, uv, (4, 4), compile_expression(text), 1.0)


def _warm_setup(k):
    """:func:`_warm` for the set-up kernels (core.compiled.setup), with the layouts the set-up
    passes (C-contiguous)."""
    import numpy as np
    i64 = np.int64
    uvs = np.array([[[0.1, 0.1], [0.9, 0.1], [0.1, 0.9]], [[0.9, 0.1], [0.9, 0.9], [0.1, 0.9]]])
    t = uvs.shape[0]
    fixed, area2, winding = np.zeros((t, 3, 2), i64), np.zeros(t, i64), np.zeros(t)
    box, coef = np.zeros((t, 4), i64), np.zeros((3, t, 3), i64)
    unbias, oriented = np.zeros((3, t), i64), np.zeros(t, i64)
    for clip in (True, False):
        count = k.raster_setup(uvs, 4, 4, clip, fixed, area2, winding, box, coef, unbias, oriented)
    active = k.active_triangles(box, count)
    start, triangles, column = k.bin_triangles(box, active, 128, 1, 1)
    for ordered in (True, False):
        k.region_triangles(start, triangles, column, box, 128, 1, 1, 0, 0, 4, 4, ordered)
    k.surface_areas(np.zeros((t, 3, 3)))
    k.box_spans(box, active)
    k.cell_triangles(box, active, 4)
    points = k.point_ids(fixed)
    islands, border = k.island_labels(*points, area2)
    vertex = np.array([[0, 1, 2], [1, 3, 2]], i64)
    k.distinct_rows(vertex)
    k.vertex_rows(vertex, vertex.ravel(), 4)
    k.near_roots(np.zeros((2, 3)), np.zeros(2, i64), np.zeros(3), 2e-6, 1e-6)
    neighbour, edge = np.full((t, 3), -1, i64), np.full((t, 3), -1, i64)
    k.edge_pairs(vertex, neighbour, edge)
    k.edge_flags(neighbour, edge, vertex, fixed, area2, islands, np.zeros((t, 3), bool), np.zeros((t, 3), bool))
    k.end_partners(np.flatnonzero(border), *points, islands)


# a bake of fewer texels (sub-samples) than this does not import numba (about a second with its
# kernels' cache) but uses the kernels once loaded
LOAD_FROM = 512 * 512


def load_kernels(texels=None):
    """(the compiled kernels module, or None on the numpy path; seconds spent importing numba and
    compiling or loading the kernels in this call, 0 after the first). ``texels``: the bake's
    size, below LOAD_FROM the kernels are used only if already loaded (None: load them)."""
    if texels is not None and texels < LOAD_FROM and "kernels" not in _state:
        return None, 0.0
    numba, _ = _load()
    if numba is None or _state.get("forced"):
        return None, 0.0
    with _lock:
        if "kernels" in _state:
            return _state["kernels"], 0.0
        t0 = time.perf_counter()
        from . import kernels as compiled_kernels
        _warm(compiled_kernels)
        warm_up.record("bake", compiled_kernels, cache_root())
        _state["kernels"] = compiled_kernels
        return compiled_kernels, time.perf_counter() - t0 + _state.pop("import_seconds", 0.0)


# the set-up is compiled (core.compiled.setup) for a mesh of at least this many triangles: its
# kernels take about 14 s to compile the first time after installing (0.06 s from numba's cache
# later), where numpy sets up a mesh in about 4 us per triangle
SETUP_FROM = 250_000


class Kernels:
    """The code one bake runs, decided once by :func:`decide` and handed to every stage that has
    a compiled twin (the rasterizer's set-up, the seams, the welding, the smooth base, the tiles,
    the margins): where a kernel is None its numpy twin runs, and each numpy function names its
    compiled twin in its docstring.

    Attributes
    ----------
    bake : core.compiled.kernels, or None on the numpy path
    setup : core.compiled.setup, or None: the per-triangle set-up by numpy (a small mesh, or the
        numpy path)
    path : str, the summary's words: 'numba X.Y', or 'numpy (why)'
    seconds : float, spent importing numba and compiling or loading the kernels for this bake
    """

    __slots__ = ("bake", "setup", "path", "seconds")

    def __init__(self, bake=None, setup=None, path="numpy", seconds=0.0):
        self.bake, self.setup, self.path, self.seconds = bake, setup, path, seconds

    @property
    def compiled(self):
        """True on the compiled path (the bake's kernels are numba's)."""
        return self.bake is not None

    def expression(self, displacement, grid=False):
        """The compiled kernel of an expression source (:func:`expression_kernel`), or None: on
        the numpy path, or where the expression was not compiled for this bake."""
        return expression_kernel(displacement, grid=grid) if self.bake is not None else None

    def __repr__(self):
        setup = "compiled" if self.setup is not None else "numpy"
        return f"Kernels({self.path!r}, set-up {setup})"


# the numpy path: what a stage runs when no kernels are handed to it
NUMPY = Kernels(path="numpy")


def decide(texels, triangles, early=None):
    """A bake's path, decided here once for every bake (core.baker, for core.pipeline; the UDIM tiles and every
    front end bake through it) and recorded for :func:`paths_taken`: a :class:`Kernels` for a
    bake of ``texels`` sub-samples of a mesh of ``triangles`` (the compiled set-up from
    SETUP_FROM triangles, or once loaded; :func:`load_kernels`, :func:`load_setup`). Where numba's
    cache lacks the kernels (:func:`cold`) the bake takes the numpy path, and numpy's set-up where
    it lacks the set-up's. ``early``: None, or a callable given the compiled set-up as soon as
    it is loaded, before the bake's kernels are (work on the set-up kernels, which release the
    GIL, may then run beside their loading); not called when the set-up is numpy's."""
    waits = not _state.get("forced") and texels >= LOAD_FROM and cold("bake")
    if not waits and compiles(texels):
        _announce("bake")
    seconds, called = 0.0, False
    if early is not None and not waits and triangles >= SETUP_FROM and _loads_kernels(texels) and not cold("setup"):
        seconds += _load_setup_for(triangles)
        if _state.get("setup") is not None:
            early(_state["setup"])
            called = True
    fast, loading = (None, 0.0) if waits else load_kernels(texels)
    seconds += loading
    setup_cold = fast is not None and triangles >= SETUP_FROM and cold("setup")
    if fast is not None and not setup_cold and not called:
        seconds += _load_setup_for(triangles)
    with _lock:
        _taken.append("numpy" if fast is None else "numba")
    if fast is None:
        return Kernels(path=f"numpy ({why_numpy(texels)})", seconds=seconds)
    return Kernels(fast, _state.get("setup"), describe() + (SETUP_COLD if setup_cold else ""), seconds)


def _loads_kernels(texels):
    """True where :func:`load_kernels` will give the bake's kernels (numba imports: it is
    imported here)."""
    if _state.get("forced") or (texels < LOAD_FROM and "kernels" not in _state):
        return False
    return _load()[0] is not None


def _load_setup_for(triangles):
    """:func:`load_setup` for a bake of ``triangles``, announced where it compiles."""
    if triangles >= SETUP_FROM and _compiling("setup"):
        _announce("setup")
    return load_setup(triangles, after_kernels=False)


def loaded():
    """A :class:`Kernels` of whatever is loaded now (no :class:`numpy_path` in force), without
    deciding or loading anything: for tools and tests that call a stage directly."""
    if "kernels" not in _state or _state.get("forced"):
        return NUMPY
    return Kernels(_state["kernels"], _state.get("setup"), describe())


def paths_taken():
    """The path of every bake decided since :func:`reset` (or since the process began), in
    order: a list of 'numba' and 'numpy'."""
    with _lock:
        return list(_taken)


def reset():
    """Forget the loaded kernels, the compiled set-up and expressions, any :class:`numpy_path`
    in force and the record of :func:`paths_taken`: the next bake decides its path as in a fresh
    process. numba's import (and DNB_ACCEL's verdict) stays: importing it again would change
    nothing, and the kernels load again from numba's cache."""
    with _lock:
        for key in ("kernels", "setup", "expressions", "forced"):
            _state.pop(key, None)
        _taken.clear()


def load_setup(triangles=None, after_kernels=True):
    """Load the compiled set-up kernels (once the bake's kernels are loaded, unless not
    ``after_kernels``: :func:`decide` loads them first for a bake that will load both) for a
    mesh of ``triangles`` (None: whatever its size); returns the seconds spent compiling or
    reading them (0 when they were loaded already or are not wanted). Once loaded they serve
    every later bake: their arrays are the numpy set-up's."""
    if (after_kernels and "kernels" not in _state) or (triangles is not None and triangles < SETUP_FROM):
        return 0.0
    if _load()[0] is None or _state.get("forced"):
        return 0.0
    with _lock:
        if "setup" in _state:
            return 0.0
        t0 = time.perf_counter()
        from . import setup as compiled_setup
        _warm_setup(compiled_setup)
        warm_up.record("setup", compiled_setup, cache_root())
        _state["setup"] = compiled_setup
        return time.perf_counter() - t0


class numpy_path:
    """Context manager: bakes started inside it take the numpy path (tests compare the two)."""

    def __enter__(self):
        with _lock:
            _state["forced"] = _state.get("forced", 0) + 1
        return self

    def __exit__(self, *exc):
        with _lock:
            # 0 after a reset() inside the context
            _state["forced"] = max(_state.get("forced", 0) - 1, 0)


def expression_kernel(expression, grid=False, compile=False, derivatives=False, second=False):
    """The numba kernel of an expression (core.compiled.emit.scalar_source, or with ``grid`` its
    scalar_grid_source, with ``derivatives`` its derivative_source, with ``second`` its
    second_derivative_source), shared by expressions of the same source; compiled here only with
    ``compile`` (:func:`prepare` does, for bakes large enough to pay for it; only then is numba
    loaded here). None on the numpy path, for an expression without scalar source or one not
    compiled."""
    kind = "second" if second else "derivatives" if derivatives else "grid" if grid else "point"
    source = getattr(expression, _SOURCES[kind], None)
    if source is None:
        return None
    if compile:
        if load_kernels()[0] is None:
            return None
    elif "kernels" not in _state or _state.get("forced"):
        return None
    with _lock:
        compiled = _state.setdefault("expressions", {})
        if source not in compiled and compile:
            compiled[source] = _compile_expression(source, kind)
        return compiled.get(source)


def cache_folder():
    """Where expression kernels are kept between sessions: ``expressions`` in :func:`cache_root`."""
    return os.path.join(cache_root(), "expressions")


_HEADER = "import numba\nimport numpy as np\n\n\n"
_SOURCES = {"derivatives": "derivative_source", "grid": "scalar_grid_source", "point": "scalar_source",
            "second": "second_source"}


def _module_path(source):
    """The module name and file of an emitted source in :func:`cache_folder`."""
    name = "dnb_expression_" + hashlib.sha256(source.encode()).hexdigest()[:24]
    return name, os.path.join(cache_folder(), name + ".py")


def _never_compiled(expression, kinds):
    """Whether a kernel of ``expression`` of one of ``kinds`` has no module file in the cache
    folder yet (never compiled on this machine: numba compiles it now, not from its cache)."""
    for kind in kinds:
        source = getattr(expression, _SOURCES[kind], None)
        if source is not None and source not in _state.get("expressions", {}) and \
                not os.path.exists(_module_path(_HEADER + source)[1]):
            return True
    return False


def _source_module(source):
    """The emitted source as a module file in :func:`cache_folder` (numba caches only functions
    read from a file), imported; None where the folder cannot be written (then the kernel is
    compiled in every session). The file is named by the source's hash and rewritten only when
    its content differs, so numba's cache of it stays valid."""
    import importlib.util
    name, path = _module_path(source)
    folder = cache_folder()
    try:
        with open(path, encoding="utf-8") as f:
            current = f.read()
    except OSError:
        current = None
    try:
        if current != source:
            os.makedirs(folder, exist_ok=True)
            temporary = f"{path}.{os.getpid()}.{threading.get_ident()}.tmp"
            with open(temporary, "w", encoding="utf-8") as f:
                f.write(source)
            os.replace(temporary, path)
        if name in sys.modules:
            return sys.modules[name]
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except (OSError, ImportError, SyntaxError):
        return None
    # numba's cache finds a kernel's module by name when it loads the kernel
    sys.modules[name] = module
    return module


def _compile_expression(source, kind):
    """njit the emitted source (core.expression: fixed names, numbers by repr(float), operators
    and functions from fixed tables, never the user's text) and call it once (compiles, or
    loads numba's cache of it from an earlier session)."""
    import numpy as np
    module = _source_module(_HEADER + source)
    options = {"nogil": True, "error_model": "numpy", "boundscheck": False}
    name = {"grid": "grid_kernel", "point": "kernel", "derivatives": "derivative_kernel",
            "second": "second_kernel"}[kind]
    if module is not None:
        fn, options["cache"] = getattr(module, name), True
    else:
        namespace = {"np": np, "numba": _state["numba"]}
        exec(compile(source, "<displacement expression>", "exec"), namespace)  # noqa: S102
        fn = namespace[name]
    kernel = _state["numba"].njit(**options)(fn)
    if kind == "grid":
        chans = np.zeros((3, 1, 1))
        kernel(np.ones((1, 1), dtype=bool), chans, np.zeros((3, 1, 1), np.float32), 0, 0, 1, 1, 0, 1.0, chans)
    elif kind == "derivatives":
        f64, uv = np.zeros((3, 1)), np.zeros((2, 1))
        kernel(f64, f64, uv, f64, f64, uv, f64, f64, uv, np.zeros((3, 1)), np.zeros((2, 3, 1)))
    elif kind == "second":
        f64, uv = np.zeros((3, 1)), np.zeros((2, 1))
        kernel(f64, f64, uv, np.zeros((2, 3, 1)), np.zeros((2, 3, 1)), np.zeros((2, 2, 1)), np.zeros((3, 3, 1)),
               np.zeros((3, 3, 1)), np.zeros((3, 2, 1)), np.zeros((3, 1)), np.zeros((2, 3, 1)), np.zeros((3, 3, 1)))
    else:
        f64 = np.zeros((1, 3))
        kernel(f64, f64, np.zeros((1, 2)), np.zeros((3, 1)))
    return kernel


# an expression is compiled for a bake of at least this many texels (sub-samples): compiling
# takes 0.2 to 1 s, which numpy's evaluation of a smaller map does not cost
COMPILE_EXPRESSIONS_FROM = 1024 * 1024


def prepare(displacement, texels, kinds=("point", "grid")):
    """Compile what the compiled path needs for a bake of ``texels`` texels (sub-samples) of a
    displacement source (an expression, a source wrapping one in ``source``, or one listing the
    expressions it calls in ``sources``) before its
    tiles run: the kernels ``kinds`` of :func:`expression_kernel` ('point', 'grid' for the
    paper's method, 'derivatives' for the smooth one's, 'second' for its curvature map); returns
    the seconds spent compiling
    (0 when nothing was compiled)."""
    if texels < COMPILE_EXPRESSIONS_FROM:
        return 0.0
    t0 = time.perf_counter()
    before = len(_state.get("expressions", {}))
    seen, said = 0, _state.setdefault("announced", set())
    while displacement is not None and seen < 8:
        # a source that evaluates by several expressions (a material's compiled twins) lists them
        for source in [displacement, *getattr(displacement, "sources", ())]:
            key = getattr(source, "text", id(source))
            if key not in said and load_kernels()[0] is not None and _never_compiled(source, kinds):
                _announce("expression")  # seconds without progress (a noise() compiles for about 3 s)
                said.add(key)
            for kind in kinds:
                expression_kernel(source, grid=kind == "grid", derivatives=kind == "derivatives",
                                  second=kind == "second", compile=True)
        displacement, seen = getattr(displacement, "source", None), seen + 1
    return time.perf_counter() - t0 if len(_state.get("expressions", {})) > before else 0.0
