"""``colour-histogram``: a tiny, deterministic encoder without a network (NumPy and OpenCV only).

Each frame is shrunk to 64 x 64 and described by where its colours lie: a
joint RGB histogram of 8 x 8 x 8 bins over the whole frame and one of 4 x 4 x 4
bins over each quarter (2 x 2 grid), square-rooted so that cosine similarity is
the Hellinger affinity; 768 dimensions, non-negative, unit length. A
per-example colour baseline (what a robot without a CNN could do), a
fraction of EfficientNet-Lite's accuracy, and about a millisecond per frame
with no model to load: what tests of the plumbing (web, chat, memory, crash,
concurrency, ROS) use so they do not pay for EfficientNet.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fastvg.errors import UnknownEncoderError
from fastvg.vision.encoders import Encoder, register_encoder
from fastvg.vision.preprocess import resize_square, validate_frame

#: Side the frame is shrunk to before counting colours.
SIDE = 64
#: Bins per channel: of the whole frame's histogram and of each quarter's.
GLOBAL_BINS = 8
QUARTER_BINS = 4


def _joint_histogram(pixels: np.ndarray, bins: int) -> np.ndarray:
    """Normalised joint RGB histogram (bins**3,) of (n, 3) uint8 pixels."""
    q = pixels.astype(np.int64) * bins // 256
    codes = (q[:, 0] * bins + q[:, 1]) * bins + q[:, 2]
    counts = np.bincount(codes, minlength=bins**3).astype(np.float32)
    return counts / max(1, pixels.shape[0])


class ColourHistogram:
    """The colour-histogram encoder (see the module docstring)."""

    name = "colour-histogram"
    dim = GLOBAL_BINS**3 + 4 * QUARTER_BINS**3
    backend = "numpy"

    def encode(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Features (n, 768) of RGB uint8 frames of any size."""
        out = np.empty((len(images), self.dim), dtype=np.float32)
        half = SIDE // 2
        for i, img in enumerate(images):
            small = resize_square(validate_frame(img), SIDE)
            parts = [_joint_histogram(small.reshape(-1, 3), GLOBAL_BINS)]
            for r in (0, half):
                for c in (0, half):
                    parts.append(_joint_histogram(small[r:r + half, c:c + half].reshape(-1, 3), QUARTER_BINS))
            v = np.sqrt(np.concatenate(parts))
            out[i] = v / max(float(np.linalg.norm(v)), 1e-12)
        return out


def _make(backend: str = "numpy", **options: object) -> Encoder:
    if backend not in ("numpy", "torch"):  # "torch" is what load_encoder's auto backend names by default
        raise UnknownEncoderError(f"Unknown backend {backend!r} for colour-histogram; it has only 'numpy'.")
    if options:
        raise UnknownEncoderError(f"colour-histogram takes no options, got {', '.join(options)}.")
    return ColourHistogram()


register_encoder("colour-histogram", _make, auto_backend=lambda: "numpy")
