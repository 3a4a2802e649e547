"""One exception family for fastvg.

Every error a user can cause carries a message that says what to do next;
interfaces turn these into friendly replies or exit codes, never tracebacks.
"""
from __future__ import annotations


class FastvgError(Exception):
    """Base of every error fastvg raises on purpose."""


class InvalidImageError(FastvgError):
    """An image that cannot be decoded, is empty, too small or too large."""


class InvalidLabelError(FastvgError):
    """A label that is empty, too long, or holds path or control characters."""


class CameraError(FastvgError):
    """A frame source that cannot be opened or read."""


class MemoryInUseError(FastvgError):
    """Another process holds the memory directory."""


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
