"""Image encoders: the pretrained CNN that turns a frame into a feature vector.

An encoder is identified by a string (``efficientnet-lite0``); that string is
stored with every cached feature so that features of two encoders never mix.
The preprocessing belongs to the encoder: callers hand over RGB uint8 frames of
any size. Weights come from PyPI packages that carry them; nothing is
downloaded at run time.

Use :func:`load_encoder`; :func:`available_encoders` lists the names.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from fastvg.config import DEFAULT_ENCODER
from fastvg.errors import FastvgError, UnknownEncoderError
from fastvg.registry import Registry
from fastvg.vision.efficientnet_lite import (  # noqa: F401
    EFFICIENTNET_LITE,
    FEATURE_DIM,
    EfficientNetLiteSpec,
    efficientnet_lite_input,
    file_sha256,
    load_torch_model,
    pool_feature_map,
    power_names,
)
from fastvg.vision.preprocess import validate_frame

log = logging.getLogger(__name__)


@runtime_checkable
class Encoder(Protocol):
    """What every encoder offers.

    name: registry name stored with every feature; dim: feature size;
    encode: frames (RGB uint8, any size) -> float32 array (n, dim).
    """

    name: str
    dim: int

    def encode(self, images: Sequence[np.ndarray]) -> np.ndarray: ...


def feature_key(encoder: Encoder) -> str:
    """The name an encoder's features are stored and cached under (memory, feature cache, snapshots).

    Its name, unless its features depend on more than the name says: an int8
    model's features change with its quantisation recipe and with the CPU's int8
    kernels, so it keys them by ``<name>@q<recipe>-<kernel fingerprint>``
    (attribute ``feature_key``), and a memory or cache made under another recipe,
    or on a machine whose kernels differ, is encoded again instead of mixing old
    features with new.
    """
    key = getattr(encoder, "feature_key", None)
    return key if isinstance(key, str) and key else encoder.name


class TorchEfficientNetLite:
    """EfficientNet-Lite on PyTorch (CPU): 1280-d features of the last conv layer, pooled as the spec says."""

    dim = FEATURE_DIM
    backend = "torch"

    def __init__(self, spec: EfficientNetLiteSpec, batch_size: int = 32) -> None:
        import torch

        self.spec = spec
        self.name = spec.name
        self.input_size = spec.input_size
        self.batch_size = batch_size
        self._torch = torch
        self._model = load_torch_model(spec)
        self._lock = threading.Lock()  # one forward at a time: torch threads are shared

    def encode(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Features (n, 1280) of RGB uint8 frames of any size."""
        return self._run(images, logits=False)

    def imagenet_logits(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """ImageNet-1k logits (n, 1000): a check that the packaged weights are the real ones."""
        return self._run(images, logits=True)

    def _run(self, images: Sequence[np.ndarray], logits: bool) -> np.ndarray:
        torch = self._torch
        out_dim = 1000 if logits else self.dim
        out = np.empty((len(images), out_dim), dtype=np.float32)
        with self._lock, torch.inference_mode():
            for start in range(0, len(images), self.batch_size):
                chunk = images[start : start + self.batch_size]
                x = torch.from_numpy(efficientnet_lite_input(chunk, self.input_size))
                if logits:
                    y = self._model(x)
                else:
                    y = pool_feature_map(self._model.extract_features(x), self.spec.gem_p, self.spec.l2)
                out[start : start + len(chunk)] = y.numpy()
        return out


EncoderFactory = Callable[..., Encoder]
#: Every encoder by name. Conv-4 encoders are known by the module that registers them, imported on first use.
ENCODERS: Registry[EncoderFactory] = Registry(
    "encoder",
    UnknownEncoderError,
    lazy={
        "conv4-omniglot": "fastvg.vision.conv4",
        "conv4-sota": "fastvg.vision.conv4",
        "colour-histogram": "fastvg.vision.histogram",
        # int8 EfficientNet-Lite (static ONNX Runtime quantisation), registered by fastvg.vision.quantise
        **{f"{name}-int8{flip}": "fastvg.vision.quantise" for name in EFFICIENTNET_LITE for flip in ("", "-flip")},
        # the average-pooled features under the power transform (sqrt), registered by fastvg.vision.power
        **dict.fromkeys(power_names(), "fastvg.vision.power"),
    },
)
_AUTO_BACKEND: dict[str, Callable[[], str]] = {}


def register_encoder(name: str, factory: EncoderFactory, auto_backend: Callable[[], str] | None = None) -> None:
    """Make an encoder loadable by name; factory(backend=..., **options) returns an Encoder.

    auto_backend() names the backend that backend="auto" picks (default "torch").
    """
    ENCODERS.register(name, factory)
    if auto_backend is not None:
        _AUTO_BACKEND[name] = auto_backend


def available_encoders() -> list[str]:
    """Registered encoder names, sorted; imports nothing."""
    return ENCODERS.names()


def _efficientnet_lite_factory(spec: EfficientNetLiteSpec) -> EncoderFactory:
    def make(backend: str = "torch", **options: object) -> Encoder:
        if backend == "torch":
            return TorchEfficientNetLite(spec, **options)  # type: ignore[arg-type]
        if backend == "onnx":
            from fastvg.vision.onnx_backend import OnnxEfficientNetLite

            return OnnxEfficientNetLite(spec, **options)  # type: ignore[arg-type]
        raise UnknownEncoderError(f"Unknown backend {backend!r} for {spec.name}; use 'onnx' or 'torch'.")

    return make


def _efficientnet_lite_auto_backend() -> str:
    from fastvg.vision.onnx_backend import onnx_available

    return "onnx" if onnx_available() else "torch"


class FlipAveraged:
    """Test-time augmentation: the mean of the L2-normalised features of a frame and of its mirror image.

    A separate encoder name (``<base>-flip``), so its features never mix with the
    base encoder's. Mirror-invariant by construction; costs two forward passes.
    On SOTA 20-way 5-shot it is worth about 2 points (docs/fewshot.md).
    """

    def __init__(self, base: Encoder) -> None:
        self.base = base
        self.name = f"{base.name}-flip"
        self.feature_key = f"{feature_key(base)}-flip"  # the name's own form when the base keys by its name
        self.dim = base.dim

    def encode(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Features (n, dim): (normalised f(x) + normalised f(mirror x)) / 2."""
        frames = [validate_frame(img) for img in images]
        mirrored = [np.ascontiguousarray(f[:, ::-1]) for f in frames]
        feats = self.base.encode(frames + mirrored)
        feats /= np.maximum(np.linalg.norm(feats, axis=1, keepdims=True), 1e-12)
        return ((feats[: len(frames)] + feats[len(frames) :]) / 2).astype(np.float32)


def _flip_factory(spec: EfficientNetLiteSpec) -> EncoderFactory:
    base = _efficientnet_lite_factory(spec)

    def make(backend: str = "torch", **options: object) -> Encoder:
        return FlipAveraged(base(backend=backend, **options))

    return make


for _spec in EFFICIENTNET_LITE.values():
    register_encoder(_spec.name, _efficientnet_lite_factory(_spec), _efficientnet_lite_auto_backend)
    register_encoder(f"{_spec.name}-flip", _flip_factory(_spec), _efficientnet_lite_auto_backend)

_CACHE: dict[tuple[str, str], Encoder] = {}
_CACHE_LOCK = threading.RLock()  # re-entrant: a factory may load the encoders it is built on


def load_encoder(name: str = DEFAULT_ENCODER, backend: str = "auto", **options: object) -> Encoder:
    """The encoder registered under name (default: the agent's, ``fastvg.config.DEFAULT_ENCODER``), loaded once
    per process and backend.

    backend: "auto" picks the fastest one available (ONNX Runtime for
    EfficientNet-Lite when onnxruntime is installed, falling back to torch if
    the ONNX model cannot be built); "torch" is the reference; "onnx" asks for
    ONNX Runtime explicitly. Both backends give the same features (within 1e-4)
    under the same name, so cached features stay valid across backends.
    """
    factory = ENCODERS.get(name)
    chosen = _AUTO_BACKEND.get(name, lambda: "torch")() if backend == "auto" else backend
    key = (name, chosen)
    with _CACHE_LOCK:
        if key not in _CACHE or options:
            try:
                encoder = factory(backend=chosen, **options)
            except (FastvgError, ImportError, RuntimeError, OSError) as exc:
                if backend != "auto" or chosen == "torch":
                    raise
                log.warning("the %s backend of %s failed (%s); using torch", chosen, name, exc)
                chosen, key = "torch", (name, "torch")
                encoder = factory(backend="torch", **options)
            if options:
                return encoder
            _CACHE[key] = encoder
        return _CACHE[key]
