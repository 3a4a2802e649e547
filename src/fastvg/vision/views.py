"""Cheap views of a frame: the mirror image, crops and their mirrors.

Used at teach time: when a person shows an object and names it, the agent may
also store the features of a few views of that frame as extra support of the
same example (the query stays one frame). Each view is a frame of the same
size as the original, so any encoder takes it as it takes a camera frame.

    from fastvg.vision.views import make_view, make_views
    make_view(frame, "flip")               # the mirror image
    make_views(frame, ("flip", "c80"))     # a list of views, in that order

View names: ``orig`` (the frame itself), ``flip`` (left-right mirror),
``c<P>`` (the centred P% crop, resized back: ``c80``), ``fc<P>`` (its mirror),
``tl``/``tr``/``bl``/``br`` (the 80% corner crops, resized back).
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np
from PIL import Image

from fastvg.vision.preprocess import validate_frame

#: The corner crops keep this fraction of each side.
CORNER_FRACTION = 0.8
_CENTRE = re.compile(r"^(f?)c(\d{2})$")


def _resize_to(crop: np.ndarray, height: int, width: int) -> np.ndarray:
    img = Image.fromarray(np.ascontiguousarray(crop))
    return np.asarray(img.resize((width, height), Image.Resampling.BILINEAR), dtype=np.uint8)


def _crop(frame: np.ndarray, top: int, left: int, height: int, width: int) -> np.ndarray:
    return _resize_to(frame[top : top + height, left : left + width], frame.shape[0], frame.shape[1])


def is_view_name(name: str) -> bool:
    """Whether make_view knows this view name."""
    m = _CENTRE.match(name)
    return name in ("orig", "flip", "tl", "tr", "bl", "br") or (m is not None and 10 <= int(m.group(2)) <= 99)


def make_view(frame: np.ndarray, name: str) -> np.ndarray:
    """The named view of an RGB uint8 frame, an array of the frame's shape (see the module docstring)."""
    frame = validate_frame(frame)
    h, w = frame.shape[:2]
    if name == "orig":
        return frame
    if name == "flip":
        return np.ascontiguousarray(frame[:, ::-1])
    m = _CENTRE.match(name)
    if m is not None and 10 <= int(m.group(2)) <= 99:
        frac = int(m.group(2)) / 100.0
        ch, cw = max(1, round(frac * h)), max(1, round(frac * w))
        out = _crop(frame, (h - ch) // 2, (w - cw) // 2, ch, cw)
        return np.ascontiguousarray(out[:, ::-1]) if m.group(1) else out
    if name in ("tl", "tr", "bl", "br"):
        ch, cw = max(1, round(CORNER_FRACTION * h)), max(1, round(CORNER_FRACTION * w))
        top = 0 if name[0] == "t" else h - ch
        left = 0 if name[1] == "l" else w - cw
        return _crop(frame, top, left, ch, cw)
    raise ValueError(f"unknown view {name!r}: use orig, flip, c<NN>, fc<NN>, tl, tr, bl or br")


def make_views(frame: np.ndarray, names: Sequence[str]) -> list[np.ndarray]:
    """The named views of one frame, in the order of names."""
    return [make_view(frame, n) for n in names]
