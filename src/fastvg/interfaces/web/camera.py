"""A frame source on the server's machine (a robot's camera), offered to the page next to the browser's."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from fastvg.vision.frames import OpenCVCamera


class ServerCamera:
    """A frame source on the server's machine (a robot's camera), offered to the page next to the browser's.

    A live camera (OpenCV) is read continuously in a thread, so the frame handed out
    is the newest. A replayed folder or a still image shows one frame until an
    utterance takes it (teaching or asking about it); the next frame is read after
    that, so the page shows the frame the next utterance will be about. The owner of
    the source closes it.
    """

    def __init__(self, source: Any) -> None:
        self.source = source
        self.description = str(getattr(source, "description", "server camera"))
        self.live = isinstance(source, OpenCVCamera)
        self._lock = threading.Lock()
        self._latest: np.ndarray | None = None
        self._taken = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self.live:
            self._thread = threading.Thread(target=self._pump, name="fastvg-web-camera", daemon=True)
            self._thread.start()

    def _pump(self) -> None:
        while not self._stop.is_set():
            frame = self.source.read()
            if frame is None:
                self._stop.wait(0.05)
                continue
            with self._lock:
                self._latest = frame

    @property
    def stream(self) -> str | None:
        """The agent's stream key of this camera (Agent.recognise): "server" when it is live, None for a replayed
        folder or a still image (their frames are separate pictures)."""
        return "server" if self.live else None

    def frame(self) -> np.ndarray | None:
        """The frame in front of the camera now (None when it has given none)."""
        with self._lock:
            if not self.live and (self._taken or self._latest is None):
                frame = self.source.read()
                if frame is not None:
                    self._latest, self._taken = frame, False
            return self._latest

    def take(self) -> np.ndarray | None:
        """The frame an utterance is about: the one in front of the camera; a replayed source moves on after it."""
        frame = self.frame()
        with self._lock:
            self._taken = True
        return frame

    def close(self) -> None:
        """Stop reading (the source itself stays open)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
