"""Error types. Every :class:`BakeError` is a user's mistake or a condition the user can fix:
front ends report its message in one line, without a traceback. A leaf module (it imports
nothing), so that any module can raise them (the no-texel refusal of core.pipeline and
core.uv_tiles alike)."""


class BakeError(Exception):
    """Base of every error a user can act on."""


class MeshError(BakeError, ValueError):
    """The mesh cannot be baked (bad shapes, non-finite values, nothing to bake)."""


# the refusal of a bake whose UVs cover no texel: how it starts (each refusal says why after it),
# and the whole refusal of UVs in no tile at all
NO_TEXEL_START = "the UV map covers no texel"
NO_TEXEL = (NO_TEXEL_START + ": every triangle has zero UV area or lies outside the 0..1 UV square; "
            "unwrap the mesh into that square")


class NoTexelError(MeshError):
    """The UV map covers no texel of the map."""


class SettingsError(BakeError, ValueError):
    """A bake setting is out of range."""


class DisplacementError(BakeError, ValueError):
    """The displacement gave values of the wrong shape or non-finite values."""


class OutputError(BakeError, OSError):
    """The output cannot be written (folder missing, not writable, disk full...)."""


class BakeCancelled(Exception):
    """The bake was cancelled through its ``cancelled`` callback."""
