"""How a server guards itself: the token, the Host check, size limits and how much work runs at once."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass

from fastvg.interfaces.web import DEFAULT_MAX_ARCHIVE_BYTES, DEFAULT_MAX_IMAGE_BYTES


@dataclass(frozen=True)
class WebSettings:
    """How the server guards itself.

    token: required on every request when set (header ``Authorization: Bearer T`` or
    ``X-Fastvg-Token``, query ``?token=T`` or the cookie the page gets).
    loopback_only: refuse requests whose Host is not a loopback name (a server bound to 127.0.0.1).
    max_image_bytes, max_archive_bytes: largest image upload (also one WebSocket frame), largest zip.
    max_frames_in_flight: most uploaded frames decoded and in use (recognised, taught, talked about)
    at once, over all clients; the others wait. Decoding itself is bounded by vision/preprocess.
    """

    token: str | None = None
    loopback_only: bool = True
    max_image_bytes: int = DEFAULT_MAX_IMAGE_BYTES
    max_archive_bytes: int = DEFAULT_MAX_ARCHIVE_BYTES
    max_frames_in_flight: int = 4


def is_loopback(host: str) -> bool:
    """Whether a bind address only accepts connections from this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False
