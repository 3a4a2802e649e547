"""int8 EfficientNet-Lite: ONNX Runtime static quantisation, calibrated on frames fastvg generates.

    from fastvg.vision.quantise import load_quantised_encoder
    enc = load_quantised_encoder("efficientnet-lite0")   # name "efficientnet-lite0-int8"
    enc.encode(frames)                                   # (n, 1280), close to the float features

The float ONNX export of :mod:`fastvg.vision.onnx_backend` is quantised once
(weights int8 per output channel, activations uint8 per tensor, QDQ format)
and cached in ``<onnx cache>/int8/<encoder>-<sha256 of the float .onnx>-<recipe>.onnx``
with its ``.sha256`` file, written atomically like the float export. The
activation ranges are calibrated on :func:`calibration_frames`: procedural
frames (coloured 1/f noise, the power spectrum of natural photographs, with
random shapes and shading), made from a seed, so no data set is involved and
none is shipped. The quantised encoder has its own name: its features never mix
with the float encoder's in a cache or a memory.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import tempfile
from pathlib import Path

import numpy as np

from fastvg.errors import FastvgError, UnknownEncoderError
from fastvg.vision.efficientnet_lite import (
    EFFICIENTNET_LITE,
    EfficientNetLiteSpec,
    efficientnet_lite_input,
    file_sha256,
)
from fastvg.vision.onnx_backend import (
    OnnxEfficientNetLite,
    cached_onnx_is_valid,
    ensure_onnx_model,
    mark_used,
    remove_stale_models,
    write_model,
)

log = logging.getLogger(__name__)

#: Frames the activation ranges are calibrated on, and their seed.
CALIBRATION_FRAMES = 96
CALIBRATION_SEED = 0
#: Suffix of the quantised encoders' names.
SUFFIX = "-int8"
#: Version of the quantisation recipe (calibration_frames and quantise_onnx): raise it when either changes
#: what a quantised graph holds, so every cached int8 model is made again.
QUANTISE_RECIPE_VERSION = 2
#: Seed of the generated frame an int8 encoder's kernel fingerprint is read from (any fixed frame would do).
FINGERPRINT_SEED = 1


def calibration_frames(n: int = CALIBRATION_FRAMES, size: int = 224, seed: int = CALIBRATION_SEED) -> list[np.ndarray]:
    """n procedural RGB uint8 frames (size x size): coloured 1/f noise with random ellipses and rectangles.

    Natural photographs have a power spectrum close to 1/f^2; these frames
    share that statistic and a photograph's range of colours and edges, which
    is what fixes the activation ranges of a convolutional network.
    """
    rng = np.random.default_rng(seed)
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    radius = np.sqrt(fx * fx + fy * fy)
    radius[0, 0] = 1.0
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    frames = []
    for _ in range(n):
        alpha = rng.uniform(0.8, 1.4)
        img: np.ndarray = np.empty((size, size, 3), dtype=np.float32)
        for c in range(3):
            spectrum = (rng.normal(size=radius.shape) + 1j * rng.normal(size=radius.shape)) / radius**alpha
            spectrum[0, 0] = 0
            field = np.fft.irfft2(spectrum, s=(size, size))
            img[:, :, c] = field / (field.std() + 1e-8)
        mix = rng.normal(size=(3, 3)) * 0.4 + np.eye(3)  # correlated channels, as in photographs
        img = img @ mix.T
        img = 128 + rng.uniform(20, 60) * img / (img.std() + 1e-8) + rng.uniform(-40, 40, size=3)
        for _ in range(int(rng.integers(1, 6))):  # objects: flat-coloured shapes with a soft shading
            cy, cx = rng.uniform(0.1, 0.9, size=2)
            ry, rx = rng.uniform(0.05, 0.35, size=2)
            colour = rng.uniform(0, 255, size=3)
            if rng.random() < 0.5:
                mask = ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 <= 1.0
            else:
                mask = (np.abs(yy - cy) <= ry) & (np.abs(xx - cx) <= rx)
            shade = 1.0 + 0.3 * (yy - cy) * rng.normal()
            img[mask] = colour[None, :] * shade[mask][:, None]
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
    return frames


@functools.lru_cache(maxsize=1)
def quantise_recipe() -> str:
    """Short digest of what shapes a quantised model besides the float one: the recipe version, the
    calibration frames' count and seed, and the ONNX Runtime version that quantised it."""
    from importlib.metadata import version

    h = hashlib.sha256()
    for part in (str(QUANTISE_RECIPE_VERSION), version("onnxruntime"), str(CALIBRATION_FRAMES), str(CALIBRATION_SEED)):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:12]


def quantise_onnx(float_model: Path, spec: EfficientNetLiteSpec, out: Path) -> Path:
    """Statically quantise float_model (QDQ, int8 weights per channel, uint8 activations) to out, atomically."""
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    frames = calibration_frames(size=spec.input_size)

    class _Frames(CalibrationDataReader):
        def __init__(self) -> None:
            self._batches = iter(
                [efficientnet_lite_input(frames[i : i + 8], spec.input_size) for i in range(0, len(frames), 8)]
            )

        def get_next(self) -> dict[str, np.ndarray] | None:
            batch = next(self._batches, None)
            return None if batch is None else {"images": batch}

    log.info("quantising %s to int8 at %s (once per float model)", spec.name, out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(float_model), str(pre), skip_symbolic_shape=True)
        q = Path(tmp) / "q.onnx"
        quantize_static(
            str(pre),
            str(q),
            _Frames(),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            # 7-bit weights: on x86 CPUs without VNNI (AVX2 / AVX-512F only) ONNX Runtime's u8 x s8 kernel
            # (VPMADDUBSW) saturates with 8-bit weights, and the features drift (min cosine to the float
            # features 0.82 against 0.96 with reduce_range on such a CPU): the same model must give the same
            # features on every machine a memory may move to
            reduce_range=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.MinMax,
            calibration_providers=["CPUExecutionProvider"],
        )
        data = q.read_bytes()
    write_model(out, data)
    return out


def ensure_quantised_model(spec: EfficientNetLiteSpec, cache_dir: Path | None = None) -> Path:
    """Path of a valid int8 model of spec's float ONNX export, quantising it when missing or corrupted."""
    float_model = ensure_onnx_model(spec, cache_dir)
    # a folder of its own: the float export's clean-up of stale files (<name>-*.onnx) must not touch these
    path = float_model.parent / "int8" / f"{spec.name}-{file_sha256(float_model)[:16]}-{quantise_recipe()}.onnx"
    if cached_onnx_is_valid(path):
        mark_used(path)
        return path
    try:
        quantise_onnx(float_model, spec, path)
    except OSError as exc:
        raise FastvgError(
            f"Cannot write the int8 model to {path.parent} ({exc.strerror}); set FASTVG_CACHE to a "
            "writable folder or use the float encoder."
        ) from None
    remove_stale_models(path, spec)
    return path


class QuantisedEfficientNetLite(OnnxEfficientNetLite):
    """EfficientNet-Lite, int8 on ONNX Runtime: 1280-d pooled features close to the float ones, faster on CPUs
    with int8 dot products (VNNI). Same preprocessing, session and options as the float ONNX encoder."""

    backend = "onnx-int8"
    name_suffix = SUFFIX

    def _ensure_model(self, spec: EfficientNetLiteSpec, cache_dir: Path | None) -> Path:
        return ensure_quantised_model(spec, cache_dir)

    @property
    def feature_key(self) -> str:
        """Features are keyed by the quantisation recipe and by this machine's int8 kernels
        (``<name>@q<recipe>-<kernel_fingerprint>``; see fastvg.vision.encoders.feature_key)."""
        return f"{self.name}@q{QUANTISE_RECIPE_VERSION}-{self.kernel_fingerprint}"

    @functools.cached_property
    def kernel_fingerprint(self) -> str:
        """What this machine's ONNX Runtime int8 kernels make of one fixed generated frame, as 8 hex digits.

        int8 features depend on the CPU (VNNI or not: u8 x s8 products saturate differently), so a memory
        or a feature cache moved to a machine whose kernels differ must not compare its stored features
        with new ones: there the fingerprint differs, the key with it, and the stored images are encoded
        again. The integer arithmetic is exact, so one machine always gives the same fingerprint; the
        features are rounded to 1e-3 so that float noise between CPUs of one kernel family rarely splits
        them (a split only costs an encode). One encode, the first time the key is asked for.
        """
        probe = calibration_frames(1, seed=FINGERPRINT_SEED)
        features = np.round(self.encode(probe).astype(np.float64) * 1000.0).astype(np.int64)
        return hashlib.sha256(features.tobytes()).hexdigest()[:8]


def load_quantised_encoder(base: str, **options: object) -> QuantisedEfficientNetLite:
    """The int8 encoder of an EfficientNet-Lite variant (base: ``efficientnet-lite0``, 1 or 2)."""
    spec = EFFICIENTNET_LITE.get(base)
    if spec is None:
        raise UnknownEncoderError(f"No int8 model of {base!r}; use one of: {', '.join(EFFICIENTNET_LITE)}.")
    return QuantisedEfficientNetLite(spec, **options)  # type: ignore[arg-type]


def _int8_factory(spec: EfficientNetLiteSpec, flip: bool):
    def make(backend: str = "onnx", **options: object):
        if backend not in ("onnx", "auto"):
            raise UnknownEncoderError(f"{spec.name}{SUFFIX} runs on ONNX Runtime only; drop backend={backend!r}.")
        from fastvg.vision.onnx_backend import onnx_available

        if not onnx_available():
            raise UnknownEncoderError(f"{spec.name}{SUFFIX} needs ONNX Runtime: run `pip install onnxruntime`.")
        enc = QuantisedEfficientNetLite(spec, **options)  # type: ignore[arg-type]
        if flip:
            from fastvg.vision.encoders import FlipAveraged

            return FlipAveraged(enc)
        return enc

    return make


def _register() -> None:
    from fastvg.vision.encoders import register_encoder

    for spec in EFFICIENTNET_LITE.values():
        register_encoder(f"{spec.name}{SUFFIX}", _int8_factory(spec, False), lambda: "onnx")
        register_encoder(f"{spec.name}{SUFFIX}-flip", _int8_factory(spec, True), lambda: "onnx")


_register()
