"""EfficientNet-Lite features under the power transform: the ``-sqrt`` encoders.

``efficientnet-lite2-int8-sqrt-flip`` is the int8 lite2 encoder whose pooled
features go through sqrt (the power transform, beta 0.5) and are then
averaged with their mirror image's (``-flip``); :func:`power_transform` is
the one implementation, which :class:`fastvg.fewshot.transforms.PowerTransform`
also uses (vision is the lower layer). The features of EfficientNet-Lite
are non-negative and heavy-tailed; the square root makes them closer to the
Gaussian a nearest-mean head assumes. On the four sets made from SOTA and
Omniglot it added +0.3 to +1.9 points (mean of three cells) to every encoder
it was measured with, on every set (docs/accuracy.md). It fits nothing, so a
frame is still encoded on its own; the name is its own, so its features never
mix with the plain encoder's.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fastvg.vision.efficientnet_lite import SQRT_SUFFIX as SUFFIX
from fastvg.vision.efficientnet_lite import power_names

__all__ = ["SUFFIX", "PowerFeatures", "power_names", "power_transform"]


def power_transform(x: np.ndarray, beta: float = 0.5) -> np.ndarray:
    """sign(x) |x|^beta elementwise, float32 (beta in (0, 1]; 1 is the identity)."""
    if not 0.0 < beta <= 1.0:
        raise ValueError(f"beta must be in (0, 1], got {beta}")
    x = np.asarray(x, dtype=np.float32)
    if beta == 0.5:
        return np.sign(x) * np.sqrt(np.abs(x))  # the common case, twice as fast as power
    return np.sign(x) * np.abs(x) ** np.float32(beta)


class PowerFeatures:
    """An encoder whose features are the base encoder's under sign(x) |x|^beta (default sqrt)."""

    def __init__(self, base: object, beta: float = 0.5) -> None:
        self.base = base
        self.beta = beta
        self.name = f"{base.name}{SUFFIX}"  # type: ignore[attr-defined]
        self.dim = base.dim  # type: ignore[attr-defined]

    def encode(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Features (n, dim) of RGB uint8 frames: the base features, transformed."""
        return power_transform(self.base.encode(images), self.beta)  # type: ignore[attr-defined]


def _factory(base_name: str, flip: bool):
    def make(backend: str = "auto", **options: object):
        from fastvg.vision.encoders import _AUTO_BACKEND, ENCODERS, FlipAveraged

        # the base's factory, not load_encoder: load_encoder holds its cache lock while it calls this factory
        chosen = _AUTO_BACKEND.get(base_name, lambda: "torch")() if backend == "auto" else backend
        enc = PowerFeatures(ENCODERS.get(base_name)(backend=chosen, **options))
        return FlipAveraged(enc) if flip else enc

    return make


def _register() -> None:
    from fastvg.vision.encoders import register_encoder

    for name in power_names():
        flip = name.endswith("-flip")
        base = name[: -len("-flip")] if flip else name
        # "auto" is passed on, so the base encoder picks its own backend (ONNX Runtime when installed)
        register_encoder(name, _factory(base[: -len(SUFFIX)], flip), lambda: "auto")


_register()
