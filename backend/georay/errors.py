"""Exceptions the user can act on.

Every failure that bad input can cause has its own class. ``kind`` is the name that the JSON
progress protocol reports (``{"event": "error", "kind": ...}``), so the QGIS plugin can tell a
bad parameter from a crash. Messages name the file or parameter and say what to do.
"""


class GeoRayError(Exception):
    """Base class of all errors GeoRay reports to the user."""

    kind = "GeoRayError"


class BadInput(GeoRayError):
    """An input file or parameter is unusable; the message says which one and why."""

    kind = "BadInput"


class RPCError(BadInput):
    """An RPC camera model could not be read or is invalid."""

    kind = "RPCError"


class NoRPCError(RPCError):
    """An image carries no RPC metadata."""

    kind = "NoRPC"


class UnsupportedRPCFormat(RPCError):
    """An RPC file is in a format GeoRay does not read."""

    kind = "UnsupportedRPCFormat"


class InvalidRPCError(RPCError):
    """An RPC file was read but its content is truncated, non-finite or degenerate."""

    kind = "InvalidRPC"


class LocalizationError(GeoRayError):
    """Inverse projection (image to ground) did not converge."""

    kind = "LocalizationError"


class GridMissingError(GeoRayError):
    """A PROJ grid (e.g. the EGM96 geoid) that a datum conversion needs is not installed."""

    kind = "GridMissing"


class Cancelled(GeoRayError):
    """The job was cancelled by the user."""

    kind = "Cancelled"
