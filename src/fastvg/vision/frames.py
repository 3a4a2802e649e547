"""Frame sources: where the agent's eyes look.

One ``--camera`` string picks a source (see :func:`open_camera`):

- ``0``, ``1``, ...: an OpenCV capture device
- a video file path or a stream URL (``rtsp://``, ``http://``): OpenCV
- ``dir:PATH``: a folder of images replayed in order, one per read
- ``image:PATH``: one image, always the same frame
- ``sim``: a simulated camera whose frame the driver sets (``/show PATH`` in the chat)

Every source yields RGB uint8 frames, offers ``read()`` for the latest one and
``close()``, and is a context manager. ``live`` says whether its frames are one
continuous view in time (a capture device, a video, a stream): only such frames
are recognised together with the frames before them (:func:`stream_key`).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from fastvg.errors import CameraError, InvalidImageError
from fastvg.vision.preprocess import list_images, load_image, validate_frame

CAMERA_HELP = (
    "Pass --camera dir:PATH (a folder of images), image:PATH (one image), a video file, "
    "or sim (show images with /show PATH)."
)


@runtime_checkable
class FrameSource(Protocol):
    """Anything that gives frames: read() returns the latest RGB uint8 frame, or None when it has none."""

    def read(self) -> np.ndarray | None: ...

    def close(self) -> None: ...


class _Base:
    description = "camera"
    #: whether consecutive reads are one continuous view in time (the agent may fuse their evidence)
    live = False
    #: the frame the last read() returned: what a preview shows without advancing a replayed folder
    last: np.ndarray | None = None

    def read(self) -> np.ndarray | None:  # pragma: no cover - overridden
        raise NotImplementedError

    def close(self) -> None:
        """Release the device; reading afterwards gives None."""

    def __iter__(self) -> Iterator[np.ndarray]:
        while True:
            frame = self.read()
            if frame is None:
                return
            yield frame

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SimulatedCamera(_Base):
    """A camera whose frame is set by the program driving it (tests, scripted sessions, the web page)."""

    def __init__(self, frame: np.ndarray | None = None) -> None:
        self._frame = validate_frame(frame) if frame is not None else None
        self._lock = threading.Lock()
        self.description = "sim"

    def show(self, frame: np.ndarray | str | Path) -> np.ndarray:
        """Put a frame (array or image path) in front of the camera; returns it as RGB."""
        pixels = load_image(frame) if isinstance(frame, (str, Path)) else validate_frame(frame)
        with self._lock:
            self._frame = pixels
            self.description = f"sim:{frame}" if isinstance(frame, (str, Path)) else "sim"
        return pixels

    def clear(self) -> None:
        """Nothing in front of the camera."""
        with self._lock:
            self._frame = None

    def read(self) -> np.ndarray | None:
        with self._lock:
            return self._frame

    def __iter__(self) -> Iterator[np.ndarray]:
        frame = self.read()
        if frame is not None:
            yield frame


class StillImage(SimulatedCamera):
    """One image file as a camera that always shows it."""

    def __init__(self, path: str | Path) -> None:
        super().__init__()
        self.show(path)
        self.description = f"image:{path}"


class ImageFolderCamera(_Base):
    """A folder of images replayed in order (natural sort), one per read(); loops when loop=True."""

    def __init__(self, folder: str | Path, loop: bool = False) -> None:
        self.folder = Path(folder).expanduser()
        if self.folder.is_file():
            raise CameraError(f"{self.folder} is a file, not a folder: show one image with --camera image:{folder}.")
        if not self.folder.is_dir():
            raise CameraError(f"No such folder: {self.folder}. {CAMERA_HELP}")
        self.files = list_images(self.folder)
        if not self.files:
            labels = [
                p for p in sorted(self.folder.iterdir()) if p.is_dir() and not p.name.startswith(".") and list_images(p)
            ]
            if labels:  # an ImageFolder tree: dir: replays one folder of frames, not a tree of labels
                raise CameraError(
                    f"{self.folder} holds folders of images, not images: --camera dir: replays one folder, "
                    f"e.g. --camera dir:{labels[0]}; teach a whole tree with `fastvg memory import {self.folder}`."
                )
            raise CameraError(f"{self.folder} holds no images (.png, .jpg, ...). {CAMERA_HELP}")
        self.loop = loop
        self._next = 0
        self.current: Path | None = None
        self.description = f"dir:{self.folder}"

    def read(self) -> np.ndarray | None:
        while self._next < len(self.files) or self.loop:
            if self._next >= len(self.files):
                self._next = 0
            path = self.files[self._next]
            self._next += 1
            try:
                frame = load_image(path)
            except InvalidImageError:
                continue  # a broken file in a replayed folder is skipped, as a dropped frame would be
            self.current = path
            self.description = f"dir:{path}"
            self.last = frame
            return frame
        return None


class OpenCVCamera(_Base):
    """A capture device, video file or stream through OpenCV; frames converted BGR -> RGB."""

    live = True

    def __init__(self, target: int | str) -> None:
        import cv2

        if "OPENCV_LOG_LEVEL" not in os.environ:  # its warnings would repeat our clearer error
            # set here, not through the variable: cv2 is usually loaded already (fastvg.grounding), past reading it
            cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
        self._cv2 = cv2
        self.target = target
        self._cap: cv2.VideoCapture | None = cv2.VideoCapture(target)  # None once closed
        if not self._cap.isOpened():
            self._cap.release()
            what = f"camera device {target}" if isinstance(target, int) else f"video or stream {target}"
            raise CameraError(f"Cannot open {what}: no camera there, or no permission. {CAMERA_HELP}")
        self.description = f"opencv:{target}"

    def read(self) -> np.ndarray | None:
        if self._cap is None:
            return None
        ok, bgr = self._cap.read()
        if not ok or bgr is None:
            return None
        self.last = np.ascontiguousarray(bgr[:, :, ::-1])
        return self.last

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def stream_key(camera: object) -> str | None:
    """The key the agent keeps a live camera's last frames under (Agent.recognise's stream), or None for a
    source whose frames are separate pictures (a replayed folder, a still image, the simulated camera)."""
    return str(getattr(camera, "description", "camera")) if getattr(camera, "live", False) else None


def open_camera(spec: str) -> _Base:
    """The frame source a ``--camera`` string names (see the module docstring)."""
    spec = spec.strip()
    if spec == "sim":
        return SimulatedCamera()
    if spec.startswith("dir:"):
        return ImageFolderCamera(spec[4:])
    if spec.startswith("image:"):
        try:
            return StillImage(spec[6:])
        except InvalidImageError as exc:
            raise CameraError(f"{exc} {CAMERA_HELP}") from None
    if spec.isdigit():
        return OpenCVCamera(int(spec))
    if "://" in spec or Path(spec).expanduser().is_file():
        return OpenCVCamera(spec if "://" in spec else str(Path(spec).expanduser()))
    if Path(spec).expanduser().is_dir():
        raise CameraError(f"{spec} is a folder; to replay its images pass --camera dir:{spec}.")
    if "/" in spec or "\\" in spec or Path(spec).suffix:  # it names a file, not a camera
        raise CameraError(
            f"No video file {spec!r}: it does not exist. Check the path, or use a device number "
            f"such as 0. {CAMERA_HELP}"
        )
    raise CameraError(f"Unknown camera {spec!r}. Use a device number such as 0. {CAMERA_HELP}")
