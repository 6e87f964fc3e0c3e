"""The optional compiled path: numba, when its wheels are installed (the extension's zip bundles
them per platform), else the numpy path. Both give the same maps (within 1e-5 in the encoded
colour; tests/test_accel.py).

numba is imported on the first bake that asks for it, not when the extension registers
(importing it takes about a second). Its kernels are compiled on first use and cached on disk
(``cache=True``: beside the module, or numba's own cache folder where that is read-only); the
time spent importing and compiling is reported as the bake's ``compile`` stage.

``DNB_ACCEL=numpy`` in the environment forces the numpy path.
"""

import os
import threading

_lock = threading.Lock()
_state = {}


def _load():
    """(numba module or None, reason text); imported once per process."""
    with _lock:
        if "numba" not in _state:
            if os.environ.get("DNB_ACCEL", "").strip().lower() == "numpy":
                _state["numba"], _state["reason"] = None, "DNB_ACCEL=numpy"
            else:
                try:
                    import numba
                except ImportError:
                    _state["numba"], _state["reason"] = None, "numba is not installed"
                except Exception as exc:  # noqa: BLE001 - a broken install falls back to numpy
                    _state["numba"], _state["reason"] = None, f"numba failed to import: {exc}"
                else:
                    _state["numba"], _state["reason"] = numba, f"numba {numba.__version__}"
        return _state["numba"], _state["reason"]


def available():
    """True when the numba path can run."""
    return _load()[0] is not None


def path():
    """The path bakes take: 'numba' or 'numpy'."""
    return "numba" if available() else "numpy"


def describe():
    """One line for a bake's summary: which path ran and why."""
    numba, reason = _load()
    return f"numba ({reason})" if numba is not None else f"numpy ({reason})"
