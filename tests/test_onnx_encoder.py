"""The ONNX Runtime backend: same features as torch on real SOTA images, cached export, corruption caught."""

import shutil

import numpy as np
import pytest

from conftest import SOTA_LABELS
from fastvg.vision import onnx_backend
from fastvg.vision.encoders import EFFICIENTNET_LITE, TorchEfficientNetLite, load_encoder
from fastvg.vision.onnx_backend import OnnxEfficientNetLite, cached_onnx_is_valid, onnx_model_path
from fastvg.vision.preprocess import list_images, load_image

SPEC = EFFICIENTNET_LITE["efficientnet-lite0"]


@pytest.fixture(scope="module")
def onnx_encoder() -> OnnxEfficientNetLite:
    enc = load_encoder("efficientnet-lite0", backend="onnx")
    assert isinstance(enc, OnnxEfficientNetLite)
    return enc


@pytest.fixture(scope="module")
def frames(sota) -> list[np.ndarray]:
    """One SOTA image of every label (SOTA: Cano Santín 2019, CC BY 4.0)."""
    return [load_image(list_images(sota / lbl)[i]) for lbl in SOTA_LABELS for i in (7,)]


def test_auto_picks_onnx_under_the_same_name(onnx_encoder):
    auto = load_encoder("efficientnet-lite0")
    torch_enc = load_encoder("efficientnet-lite0", backend="torch")
    assert auto is onnx_encoder
    assert isinstance(torch_enc, TorchEfficientNetLite)
    assert auto.name == torch_enc.name == "efficientnet-lite0" and auto.dim == torch_enc.dim == 1280


def test_onnx_features_equal_torch_on_sota(onnx_encoder, frames):
    torch_enc = load_encoder("efficientnet-lite0", backend="torch")
    a = onnx_encoder.encode(frames)
    b = torch_enc.encode(frames)
    assert a.shape == b.shape == (len(frames), 1280) and a.dtype == np.float32
    np.testing.assert_allclose(a, b, atol=1e-4, rtol=0)
    single = onnx_encoder.encode(frames[:1])
    np.testing.assert_allclose(single[0], a[0], atol=1e-5, rtol=0)


def test_session_uses_both_cores(onnx_encoder):
    opts = onnx_encoder._session.get_session_options()
    assert opts.intra_op_num_threads == 2


def test_cache_file_is_named_by_the_weights_checksum(onnx_encoder):
    assert onnx_encoder.model_path == onnx_model_path(SPEC)
    assert SPEC.weights_sha256() in onnx_encoder.model_path.name
    assert onnx_encoder.model_path.parent == onnx_backend.onnx_cache_dir()
    assert cached_onnx_is_valid(onnx_encoder.model_path)


def test_missing_checksum_file_makes_the_cache_invalid(onnx_encoder, tmp_path):
    copy = tmp_path / onnx_encoder.model_path.name
    shutil.copyfile(onnx_encoder.model_path, copy)
    assert not cached_onnx_is_valid(copy)
    shutil.copyfile(onnx_encoder.model_path.with_name(copy.name + ".sha256"), copy.with_name(copy.name + ".sha256"))
    assert cached_onnx_is_valid(copy)


def test_corrupted_cached_model_is_detected_and_exported_again(onnx_encoder, frames, tmp_path, monkeypatch):
    good = onnx_encoder.model_path
    path = tmp_path / good.name
    shutil.copyfile(good, path)
    shutil.copyfile(good.with_name(good.name + ".sha256"), path.with_name(path.name + ".sha256"))
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)  # zero a run of weights: the file still parses, the features would be wrong
    path.write_bytes(bytes(data))
    assert not cached_onnx_is_valid(path)
    exports = []
    real_export = onnx_backend.export_onnx
    monkeypatch.setattr(onnx_backend, "export_onnx", lambda spec, p: exports.append(p) or real_export(spec, p))

    enc = OnnxEfficientNetLite(SPEC, cache_dir=tmp_path)

    assert exports == [path]
    assert cached_onnx_is_valid(path) and path.read_bytes() == good.read_bytes()
    np.testing.assert_allclose(enc.encode(frames[:4]), onnx_encoder.encode(frames[:4]), atol=1e-6, rtol=0)
    assert not list(tmp_path.glob(".*.tmp")), "temporary files of the atomic write are left behind"
    OnnxEfficientNetLite(SPEC, cache_dir=tmp_path)
    assert exports == [path], "a valid cached model must not be exported again"


def test_auto_falls_back_to_torch_without_onnxruntime(monkeypatch):
    monkeypatch.setattr(onnx_backend, "onnx_available", lambda: False)
    enc = load_encoder("efficientnet-lite0")
    assert isinstance(enc, TorchEfficientNetLite) and enc.name == "efficientnet-lite0"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["efficientnet-lite1", "efficientnet-lite2"])
def test_bigger_variants_on_onnx_equal_torch(name, frames):
    onnx_enc = load_encoder(name, backend="onnx")
    torch_enc = load_encoder(name, backend="torch")
    assert isinstance(onnx_enc, OnnxEfficientNetLite) and onnx_enc.name == name
    assert onnx_enc.input_size == EFFICIENTNET_LITE[name].input_size
    np.testing.assert_allclose(onnx_enc.encode(frames[:8]), torch_enc.encode(frames[:8]), atol=1e-4, rtol=0)


def test_threads_do_not_spin_by_default_and_the_spinning_benchmark_runs(onnx_encoder, frames, sota):
    """Spinning off by default (it starved the match after an encode); the option changes nothing else."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    key = "session.intra_op.allow_spinning"
    assert onnx_encoder._session.get_session_options().get_session_config_entry(key) == "0"
    spinning = load_encoder("efficientnet-lite0", backend="onnx", spinning=True)
    assert spinning._session.get_session_options().get_session_config_entry(key) == "1"
    np.testing.assert_array_equal(spinning.encode(frames[:4]), onnx_encoder.encode(frames[:4]))
    script = Path(__file__).parent.parent / "benchmarks" / "ort_spinning.py"
    out = subprocess.run(
        [sys.executable, str(script), "--rounds", "1", "--json", "--sota", str(sota)],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    result = json.loads(out.stdout)
    for setting in ("on", "off"):
        assert set(result[setting]) == {
            "encode_single_ms",
            "encode_batch32_ms_per_image",
            "match_after_encode_ms",
            "encode_then_match_ms",
        }
        assert all(v > 0 for v in result[setting].values())


def test_stale_models_are_removed_only_when_unused_for_long(tmp_path):
    """Another recipe's export in a shared cache survives while in use; one unused for weeks goes."""
    import os
    import time

    current = tmp_path / f"{SPEC.name}-{'a' * 64}-r3.onnx"
    recent, old = tmp_path / f"{SPEC.name}-{'b' * 64}-r2.onnx", tmp_path / f"{SPEC.name}-{'c' * 64}-r1.onnx"
    for p in (current, recent, old):
        p.write_bytes(b"x")
        p.with_name(p.name + ".sha256").write_text("x\n")
    long_ago = time.time() - onnx_backend.STALE_AFTER_S - 60
    os.utime(old, (long_ago, long_ago))
    onnx_backend.remove_stale_models(current, SPEC)
    assert current.exists() and recent.exists() and recent.with_name(recent.name + ".sha256").exists()
    assert not old.exists() and not old.with_name(old.name + ".sha256").exists()
