"""One exception family for fastvg.

Every error a user can cause carries a message that says what to do next;
interfaces turn these into friendly replies or exit codes, never tracebacks.
Each class names the HTTP status and the short machine-readable ``kind`` the web
API answers it with (``{"error": kind, "message": str(exc)}``), so no interface
maps errors to statuses by hand.
"""

from __future__ import annotations


class FastvgError(Exception):
    """Base of every error fastvg raises on purpose."""

    #: HTTP status of the web API's answer (400: the request cannot be used as it is).
    http_status: int = 400
    #: Short machine-readable name of the error in the web API's JSON.
    kind: str = "error"


class InvalidImageError(FastvgError):
    """An image that cannot be decoded, is empty, too small or too large."""

    kind = "invalid_image"


class InvalidLabelError(FastvgError):
    """A label that is empty, too long, or holds path or control characters."""

    kind = "invalid_label"


class CameraError(FastvgError):
    """A frame source that cannot be opened or read."""


class MemoryInUseError(FastvgError):
    """Another process holds the memory directory."""

    http_status, kind = 409, "memory_in_use"


class NotFoundError(FastvgError):
    """A label, stored example or other named thing that does not exist."""

    http_status, kind = 404, "not_found"


class TooLargeError(FastvgError):
    """An upload or message over the size limit."""

    http_status, kind = 413, "too_large"


class MemoryCorruptError(FastvgError):
    """The store on disk does not agree with itself."""


class UnknownEncoderError(FastvgError):
    """An encoder name that is not registered."""


class UnknownHeadError(FastvgError):
    """A classifier head name that is not registered."""


class DatasetError(FastvgError):
    """A data set folder that is missing or has the wrong layout."""


class NotFittedError(FastvgError, ValueError):
    """A classifier head asked to predict (or save its fitted state) before fit()."""
