"""``colour-histogram``: a tiny, deterministic encoder without a network (NumPy and OpenCV only).

Each frame is shrunk to 63 x 63 and cut into a 3 x 3 grid; each cell is
described by a joint RGB histogram of 4 x 4 x 4 bins; the 9 histograms are
concatenated and square-rooted, so that cosine similarity is the Hellinger
affinity (576 dimensions, non-negative, unit length). Where the colours lie
in the frame, and nothing more: a colour baseline (what a robot without a CNN
could do), far below EfficientNet-Lite (SOTA 20-way 5-shot with the prototype
head: about 27% against 5% chance and EfficientNet-Lite0's 90%s; apple against
banana: 9 of 10), in about a millisecond per frame with no model to load. It is
what the tests of the plumbing (web, chat, memory, crash, concurrency, ROS)
use, so they do not pay for EfficientNet.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fastvg.errors import UnknownEncoderError
from fastvg.vision.encoders import Encoder, register_encoder
from fastvg.vision.preprocess import resize_square, validate_frame

#: Cells per side of the grid, pixels per cell side, bins per colour channel.
GRID = 3
CELL = 21
BINS = 4


def _joint_histogram(pixels: np.ndarray, bins: int) -> np.ndarray:
    """Normalised joint RGB histogram (bins**3,) of (n, 3) uint8 pixels."""
    q = pixels.astype(np.int64) * bins // 256
    codes = (q[:, 0] * bins + q[:, 1]) * bins + q[:, 2]
    counts = np.bincount(codes, minlength=bins**3).astype(np.float32)
    return counts / max(1, pixels.shape[0])


class ColourHistogram:
    """The colour-histogram encoder (see the module docstring)."""

    name = "colour-histogram"
    dim = GRID * GRID * BINS**3
    backend = "numpy"

    def encode(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Features (n, 576) of RGB uint8 frames of any size."""
        out = np.empty((len(images), self.dim), dtype=np.float32)
        for i, img in enumerate(images):
            small = resize_square(validate_frame(img), GRID * CELL)
            cells = [
                small[r * CELL : (r + 1) * CELL, c * CELL : (c + 1) * CELL].reshape(-1, 3)
                for r in range(GRID)
                for c in range(GRID)
            ]
            v = np.sqrt(np.concatenate([_joint_histogram(cell, BINS) for cell in cells]))
            out[i] = v / max(float(np.linalg.norm(v)), 1e-12)
        return out


def _make(backend: str = "numpy", **options: object) -> Encoder:
    if backend not in ("numpy", "torch"):  # "torch": what a caller asking for the reference backend gets
        raise UnknownEncoderError(f"Unknown backend {backend!r} for colour-histogram; it has only 'numpy'.")
    if options:
        raise UnknownEncoderError(f"colour-histogram takes no options, got {', '.join(options)}.")
    return ColourHistogram()


register_encoder("colour-histogram", _make, auto_backend=lambda: "numpy")
