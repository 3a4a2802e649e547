"""Bounds on the memory that images take in a server: a pixel budget over everything decoded at once.

Decoding costs memory in proportion to an image's pixels, whatever its file size (a 143 KB PNG of
49 megapixels took 550 MB), so the service (service.py) holds pixels from this budget, read from
the image's header before decoding, until it is done with the frame.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import io
import threading
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from PIL import Image

#: Images at least this large give their memory back to the system when done (see PixelBudget).
TRIM_AFTER_PIXELS = 4_000_000


def _libc_malloc_trim() -> Callable[[int], int] | None:
    try:
        trim: Callable[[int], int] = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None
    return trim


_MALLOC_TRIM = _libc_malloc_trim()


def give_back_free_memory() -> None:
    """Return freed heap memory to the system (glibc's malloc_trim; nothing elsewhere).

    Pillow decodes a large image into many 16 MB blocks from the decoding thread's malloc arena;
    freed, they stay in that arena, and each server thread has its own, so without this the
    server's resident memory grew by about 300 MB per thread that had decoded a large image
    (2.7 GB after 8 clients, though the budget let one decode at a time).
    """
    if _MALLOC_TRIM is not None:
        _MALLOC_TRIM(0)


class PixelBudget:
    """How many decoded pixels may be in memory at once, over every request and WebSocket.

    Decoding an image costs memory in proportion to its pixels (a 143 KB PNG of 49 megapixels
    took 550 MB), so the budget counts pixels, read from the image's header before decoding:
    many camera frames fit at once, while a pixel-dense image waits until it is alone. An image
    larger than the whole budget runs when nothing else is in flight.
    """

    def __init__(self, pixels: int) -> None:
        self.pixels = pixels
        self.in_use = 0
        self._cond = threading.Condition()

    @contextmanager
    def hold(self, pixels: int) -> Iterator[None]:
        """Wait until these pixels fit in the budget, hold them for the block."""
        pixels = max(0, min(pixels, self.pixels))
        with self._cond:
            self._cond.wait_for(lambda: self.in_use + pixels <= self.pixels)
            self.in_use += pixels
        try:
            yield
        finally:
            if pixels >= TRIM_AFTER_PIXELS:
                give_back_free_memory()
            with self._cond:
                self.in_use -= pixels
                self._cond.notify_all()


def header_pixels(data: bytes) -> int:
    """Width x height from an image's header, without decoding it (0 when there is no readable header:
    decoding then fails at once)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with Image.open(io.BytesIO(data)) as img:
                w, h = img.size
        return int(w) * int(h)
    except Exception:  # noqa: BLE001 - any failure here is reported by decode_image itself
        return 0
