"""EfficientNet-Lite on ONNX Runtime: the fast CPU backend of the encoders in :mod:`fastvg.vision.encoders`.

The ONNX graph is exported from the packaged torch weights on first use
(``torch.onnx.export``) and cached as
``<cache dir>/onnx/<encoder>-<sha256 of the weights>-<recipe>.onnx`` next to
a ``.sha256`` file that holds the checksum of the .onnx file itself. A cached
file whose checksum differs (a torn or corrupted write), or that ONNX Runtime
cannot load, is exported again. New weights give a new file name, and so does a
new export recipe (``recipe``: :data:`EXPORT_RECIPE_VERSION`, raised by hand
when the way the graph is built changes, and a digest of the torch and model
package versions and the opset; see :func:`export_recipe`), so a change to how
the torch model is built never leaves a stale graph in use. Both files are written to a temporary name,
fsynced and renamed, so a crash never leaves a half-written model under the
real name. Every export is checked against torch on a probe batch before it is
kept.

Features are the torch encoder's (the last conv layer pooled as the spec says:
average, or generalised mean for the ``-gem`` graphs; 1280-d) within 1e-4; the
torch encoder stays the reference and the fallback.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import logging
import os
import re
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fastvg.config import default_cache_dir
from fastvg.errors import FastvgError
from fastvg.vision.efficientnet_lite import (
    FEATURE_DIM,
    EfficientNetLiteSpec,
    efficientnet_lite_input,
    file_sha256,
    load_torch_model,
    pool_feature_map,
)

log = logging.getLogger(__name__)

#: Threads ONNX Runtime uses inside one operator: the two cores of the target machine.
DEFAULT_THREADS = 2
#: ONNX opset of the exported graphs.
OPSET = 17
#: Version of the export recipe (what export_onnx and load_torch_model do): raise it when either changes how
#: the graph is built, so every cached export is made again. (The pooling is in the graph's name, so the
#: -gem graphs needed no new version: an average-pooled graph's name and file are what they were.)
EXPORT_RECIPE_VERSION = 1
#: Largest difference from the torch features that an export may show on its probe batch.
EXPORT_TOLERANCE = 1e-4


def onnx_available() -> bool:
    """Whether onnxruntime can be imported (the "auto" backend then picks ONNX)."""
    return importlib.util.find_spec("onnxruntime") is not None


def onnx_cache_dir() -> Path:
    """Folder of the exported .onnx files: <fastvg cache dir>/onnx."""
    return default_cache_dir() / "onnx"


def _write_atomic(path: Path, data: bytes) -> None:
    """Write data to path through a fsynced temporary file in the same folder and a rename."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@functools.lru_cache(maxsize=1)
def export_recipe() -> str:
    """What shapes an export besides the weights: ``v<EXPORT_RECIPE_VERSION>-`` and a digest of the versions.

    The digest covers the versions of torch (the exporter) and of
    efficientnet-lite-pytorch (the model code) and the opset.
    """
    from importlib.metadata import version

    parts = (version("efficientnet-lite-pytorch"), version("torch").split("+")[0], str(OPSET))
    return f"v{EXPORT_RECIPE_VERSION}-" + hashlib.sha256("\0".join(parts).encode()).hexdigest()[:8]


def onnx_model_path(spec: EfficientNetLiteSpec, cache_dir: Path | None = None) -> Path:
    """Where the ONNX export of these weights lives (it may not exist yet)."""
    folder = cache_dir if cache_dir is not None else onnx_cache_dir()
    return folder / f"{spec.name}-{spec.weights_sha256()}-{export_recipe()}.onnx"


def cached_onnx_is_valid(path: Path) -> bool:
    """True when path and its .sha256 file exist and the file's checksum is the recorded one."""
    digest_file = path.with_name(path.name + ".sha256")
    if not path.is_file() or not digest_file.is_file():
        return False
    recorded = digest_file.read_text(encoding="ascii", errors="replace").strip()
    return recorded == file_sha256(path)


def export_onnx(spec: EfficientNetLiteSpec, path: Path) -> Path:
    """Export the torch model's pooled features (spec's pooling) to ONNX at path, atomically, with its checksum."""
    import io
    import warnings

    import torch

    class _PooledFeatures(torch.nn.Module):
        def __init__(self, model: Any) -> None:  # an EfficientNet (the package has no types)
            super().__init__()
            self.model = model

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return pool_feature_map(self.model.extract_features(x), spec.gem_p, spec.l2)

    log.info("exporting %s to ONNX at %s (once per weights file)", spec.name, path)
    module = _PooledFeatures(load_torch_model(spec)).eval()
    example = torch.zeros((2, 3, spec.input_size, spec.input_size), dtype=torch.float32)
    buf = io.BytesIO()
    with warnings.catch_warnings(), torch.inference_mode():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation and tracer notices
        torch.onnx.export(
            module,
            (example,),
            buf,  # type: ignore[arg-type]  # the stubs omit file objects, which export writes to
            dynamo=False,
            opset_version=OPSET,
            input_names=["images"],
            output_names=["features"],
            dynamic_axes={"images": {0: "batch"}, "features": {0: "batch"}},
        )
    data = buf.getvalue()
    _verify_export(data, module, spec)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_model(path, data)
    remove_stale_models(path, spec)
    return path


def write_model(path: Path, data: bytes) -> None:
    """Write a model file and the .sha256 that cached_onnx_is_valid checks, each atomically."""
    _write_atomic(path, data)
    _write_atomic(path.with_name(path.name + ".sha256"), (hashlib.sha256(data).hexdigest() + "\n").encode())


#: A model of another recipe or weights is deleted once it has not been used for this long. Not at once:
#: checkouts of different versions may share one cache (FASTVG_CACHE), and each would delete the other's.
STALE_AFTER_S = 14 * 24 * 3600


def mark_used(path: Path) -> None:
    """Record that a cached model was used now (its mtime), so the stale clean-up of others keeps it."""
    try:
        os.utime(path)
    except OSError:
        pass  # a read-only cache still serves the model; it is only never cleaned up


def is_model_of(path: Path, name: str) -> bool:
    """Whether path is a model file of the encoder graph ``name``: ``<name>-<hex digest>-<recipe>.onnx``.

    Not of another graph whose name starts with it (``efficientnet-lite2-gem-...`` is not
    ``efficientnet-lite2``'s): the digest right after the name tells them apart.
    """
    return re.fullmatch(re.escape(name) + r"-[0-9a-f]{16,64}-[^/]*\.onnx", path.name) is not None


def remove_stale_models(path: Path, spec: EfficientNetLiteSpec) -> None:
    """Delete spec's other models in path's folder (other weights or an older recipe), with their checksums,
    when they have not been used for :data:`STALE_AFTER_S`."""
    now = time.time()
    for stale in path.parent.glob(f"{spec.name}-*.onnx"):
        if stale == path or not is_model_of(stale, spec.name):
            continue
        try:
            unused = now - stale.stat().st_mtime > STALE_AFTER_S
        except OSError:
            continue
        if unused:
            stale.unlink(missing_ok=True)
            stale.with_name(stale.name + ".sha256").unlink(missing_ok=True)


def _verify_export(data: bytes, module: Callable[[Any], Any], spec: EfficientNetLiteSpec) -> None:
    """Refuse an export whose features on a fixed probe batch differ from torch's by more than the tolerance."""
    import onnxruntime as ort
    import torch

    rng = np.random.default_rng(0)
    probe = [rng.integers(0, 256, (spec.input_size, spec.input_size, 3), dtype=np.uint8) for _ in range(2)]
    x = efficientnet_lite_input(probe, spec.input_size)
    session = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
    got = session.run(None, {session.get_inputs()[0].name: x})[0]
    with torch.inference_mode():
        want = module(torch.from_numpy(x)).numpy()
    err = float(np.max(np.abs(got - want)))
    if not err <= EXPORT_TOLERANCE:
        raise RuntimeError(f"the ONNX export of {spec.name} differs from torch by {err:.2e}")


def ensure_onnx_model(spec: EfficientNetLiteSpec, cache_dir: Path | None = None) -> Path:
    """Path of a valid ONNX export of spec's weights, exporting it when missing or corrupted."""
    path = onnx_model_path(spec, cache_dir)
    if cached_onnx_is_valid(path):
        mark_used(path)
        return path
    if path.exists():
        log.warning("the cached ONNX model %s does not match its checksum; exporting it again", path)
    try:
        return export_onnx(spec, path)
    except OSError as exc:
        raise FastvgError(
            f"Cannot write the ONNX model to {path.parent} ({exc.strerror}); set FASTVG_CACHE to a writable "
            "folder or use the torch backend."
        ) from None


class OnnxEfficientNetLite:
    """EfficientNet-Lite on ONNX Runtime (CPU): the same 1280-d pooled features as the torch encoder, faster.

    threads: intra-op threads (default 2, both cores); batch_size: frames per
    run; cache_dir: where the .onnx file is kept (default <cache>/onnx);
    spinning: let ONNX Runtime's threads busy-wait between runs (off: see
    ``benchmarks/ort_spinning.py``).
    """

    dim = FEATURE_DIM
    backend = "onnx"
    #: Added to the spec's name: encoders whose graphs differ must not share features in a cache or memory.
    name_suffix = ""

    def __init__(
        self,
        spec: EfficientNetLiteSpec,
        batch_size: int = 32,
        threads: int = DEFAULT_THREADS,
        cache_dir: Path | None = None,
        spinning: bool = False,
    ) -> None:
        import onnxruntime as ort

        self.spec = spec
        self.name = spec.name + self.name_suffix
        self.input_size = spec.input_size
        self.batch_size = batch_size
        self.model_path = self._ensure_model(spec, cache_dir)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        # no busy-waiting between runs by default: on two cores the spinning threads starve what follows
        # an encode, such as the match of the frame against 10,000 labels (benchmarks/ort_spinning.py)
        opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.log_severity_level = 3
        try:
            self._session = ort.InferenceSession(str(self.model_path), opts, providers=["CPUExecutionProvider"])
        except Exception:  # a file that passed its checksum but does not load: export once more
            log.warning("ONNX Runtime cannot load %s; exporting it again", self.model_path)
            self.model_path.with_name(self.model_path.name + ".sha256").unlink(missing_ok=True)
            self.model_path = self._ensure_model(spec, cache_dir)
            self._session = ort.InferenceSession(str(self.model_path), opts, providers=["CPUExecutionProvider"])
        self._input = self._session.get_inputs()[0].name
        self._lock = threading.Lock()  # one run at a time: both threads are already in use

    def _ensure_model(self, spec: EfficientNetLiteSpec, cache_dir: Path | None) -> Path:
        """Path of a valid model file for spec (the float export here; subclasses run other graphs of it)."""
        return ensure_onnx_model(spec, cache_dir)

    def encode(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Features (n, 1280) of RGB uint8 frames of any size."""
        out = np.empty((len(images), self.dim), dtype=np.float32)
        with self._lock:
            for start in range(0, len(images), self.batch_size):
                chunk = images[start : start + self.batch_size]
                x = efficientnet_lite_input(chunk, self.input_size)
                out[start : start + len(chunk)] = self._session.run(None, {self._input: x})[0]
        return out
