"""Error types. Every :class:`BakeError` is a user's mistake or a condition the user can fix:
front ends report its message in one line, without a traceback."""


class BakeError(Exception):
    """Base of every error a user can act on."""


class MeshError(BakeError, ValueError):
    """The mesh cannot be baked (bad shapes, non-finite values, nothing to bake)."""


class SettingsError(BakeError, ValueError):
    """A bake setting is out of range."""


class DisplacementError(BakeError, ValueError):
    """The displacement gave values of the wrong shape or non-finite values."""


class OutputError(BakeError, OSError):
    """The output cannot be written (folder missing, not writable, disk full...)."""


class BakeCancelled(Exception):
    """The bake was cancelled through its ``cancelled`` callback."""
