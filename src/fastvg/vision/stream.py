"""Evidence from the stream: is the camera's view steady, and the fused features of a steady view.

A camera shows one object for many frames. :class:`SteadyView` keeps the
features of the last frames while the view stays steady (a frame-difference
test on 32 x 32 grey thumbnails) and gives their mean as the evidence for
"What is this?" or the live guess; a frame that differs starts a new view.

    view = SteadyView(max_frames=3)
    fused = view.add(frame, features)     # mean of the features of the steady frames

The mean is of the features as the encoder gave them (not normalised first):
a head centres features on its support's mean before it normalises, so the
fused vector must stay on the scale of a single frame's.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from PIL import Image

from fastvg.vision.preprocess import validate_frame

#: Side of the thumbnails the steadiness test compares.
THUMBNAIL = 32
#: Mean absolute grey difference (0..1) below which two frames show the same view: sensor noise and a
#: hand's tremor stay well under it, a new object or a turn of the camera is far above it.
DEFAULT_STEADY = 0.05


def thumbnail(frame: np.ndarray) -> np.ndarray:
    """32 x 32 grey thumbnail of an RGB frame, float32 in [0, 1]."""
    img = Image.fromarray(validate_frame(frame)).convert("L").resize((THUMBNAIL, THUMBNAIL), Image.Resampling.BILINEAR)
    return np.asarray(img, dtype=np.float32) / 255.0


def frame_difference(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute difference of two thumbnails (0: identical, 1: black against white)."""
    return float(np.mean(np.abs(a - b)))


class SteadyView:
    """The features of the last frames of a steady view, and their mean."""

    def __init__(self, max_frames: int = 3, steady: float = DEFAULT_STEADY) -> None:
        if max_frames < 1:
            raise ValueError(f"max_frames must be at least 1, got {max_frames}")
        self.max_frames = max_frames
        self.steady = steady
        self._thumbs: deque[np.ndarray] = deque(maxlen=max_frames)
        self._feats: deque[np.ndarray] = deque(maxlen=max_frames)

    def __len__(self) -> int:
        return len(self._feats)

    def add(self, frame: np.ndarray, features: np.ndarray) -> np.ndarray:
        """Add a frame and its features; the fused features of the steady view it belongs to."""
        thumb = thumbnail(frame)
        # keep the newest earlier frames that look like this one; the first that does not ends the view
        keep = 0
        for old in reversed(self._thumbs):
            if frame_difference(thumb, old) >= self.steady:
                break
            keep += 1
        while len(self._thumbs) > keep:
            self._thumbs.popleft()
            self._feats.popleft()
        f = np.asarray(features, dtype=np.float32)
        self._thumbs.append(thumb)
        self._feats.append(f)
        return np.mean(np.stack(self._feats), axis=0).astype(np.float32)

    def clear(self) -> None:
        """Forget the view (the object was taken away)."""
        self._thumbs.clear()
        self._feats.clear()
