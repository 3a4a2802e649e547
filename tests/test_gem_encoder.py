"""The -gem encoders: the last feature map pooled by the generalised mean, a graph (and a name) of its own.

SOTA: José Miguel Cano Santín 2019, CC BY 4.0.
"""

import os
import time

import numpy as np
import pytest

from conftest import SOTA_LABELS, sota_path
from fastvg.vision.efficientnet_lite import EFFICIENTNET_LITE, GEM_P, efficientnet_lite_input, load_torch_model
from fastvg.vision.encoders import available_encoders, load_encoder
from fastvg.vision.onnx_backend import is_model_of, onnx_model_path, remove_stale_models
from fastvg.vision.preprocess import load_image

pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def frames(sota) -> list[np.ndarray]:
    return [load_image(sota_path(lbl, 5)) for lbl in SOTA_LABELS[:8]]


def test_every_gem_variant_is_listed_and_none_under_sqrt():
    names = set(available_encoders())
    for i in (0, 1, 2):
        base = f"efficientnet-lite{i}-gem"
        assert {base, f"{base}-flip", f"{base}-int8", f"{base}-int8-flip"} <= names
    assert not any("gem" in n and "sqrt" in n for n in names)
    spec = EFFICIENTNET_LITE["efficientnet-lite2-gem"]
    assert spec.architecture == "efficientnet-lite2" and spec.gem_p == GEM_P and spec.input_size == 260
    assert EFFICIENTNET_LITE["efficientnet-lite2"].gem_p is None


def test_torch_gem_is_the_generalised_mean_of_the_last_feature_map(frames):
    import torch

    spec = EFFICIENTNET_LITE["efficientnet-lite0-gem"]
    model = load_torch_model(spec)
    with torch.inference_mode():
        fmap = model.extract_features(torch.from_numpy(efficientnet_lite_input(frames[:3], 224))).numpy()
    want = np.mean(np.maximum(fmap, 1e-6) ** GEM_P, axis=(2, 3)) ** (1 / GEM_P)
    got = load_encoder("efficientnet-lite0-gem", backend="torch").encode(frames[:3])
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    # not the average: GeM weighs the strongest responses more, so it is at least the mean everywhere
    assert np.all(got >= fmap.mean(axis=(2, 3)) - 1e-5) and not np.allclose(got, fmap.mean(axis=(2, 3)))


def test_onnx_gem_equals_torch_and_has_its_own_file(frames):
    enc = load_encoder("efficientnet-lite0-gem")
    assert enc.name == "efficientnet-lite0-gem" and enc.dim == 1280
    np.testing.assert_allclose(
        enc.encode(frames), load_encoder("efficientnet-lite0-gem", backend="torch").encode(frames), atol=1e-4, rtol=0
    )
    plain = load_encoder("efficientnet-lite0")
    assert enc.model_path != plain.model_path and enc.model_path.exists() and plain.model_path.exists()
    assert is_model_of(enc.model_path, "efficientnet-lite0-gem") and not is_model_of(
        enc.model_path, "efficientnet-lite0"
    )


def test_int8_gem_stays_close_to_the_float_gem(frames):
    a = load_encoder("efficientnet-lite0-gem").encode(frames)
    b = load_encoder("efficientnet-lite0-gem-int8").encode(frames)
    cos = np.sum(a * b, axis=1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    # GeM leans on the strongest positions, so the int8 error averages out less than under the mean
    # (0.97 there); the accuracy is the float one's (docs/accuracy.md)
    assert cos.mean() > 0.88 and cos.min() > 0.75, cos
    an, bn = a / np.linalg.norm(a, axis=1, keepdims=True), b / np.linalg.norm(b, axis=1, keepdims=True)
    assert np.array_equal(np.argmax(bn @ an.T, axis=1), np.arange(len(frames)))


def test_removing_stale_models_keeps_the_graphs_whose_names_start_alike(tmp_path):
    """Exporting efficientnet-lite2 again must not delete efficientnet-lite2-gem's file (both match lite2-*)."""
    spec = EFFICIENTNET_LITE["efficientnet-lite2"]
    current = onnx_model_path(spec, tmp_path)
    stale = tmp_path / f"efficientnet-lite2-{'0' * 64}-v0-00000000.onnx"
    gem = tmp_path / f"efficientnet-lite2-gem-{'1' * 64}-v1-00000000.onnx"
    month_ago = time.time() - 30 * 24 * 3600  # unused for long: stale by any rule of the clean-up
    for p in (current, stale, gem):
        p.write_bytes(b"x")
        p.with_name(p.name + ".sha256").write_text("x")
    for p in (stale, gem):
        os.utime(p, (month_ago, month_ago))
    remove_stale_models(current, spec)
    assert current.exists() and gem.exists() and gem.with_name(gem.name + ".sha256").exists()
    assert not stale.exists() and not stale.with_name(stale.name + ".sha256").exists()
