"""The -gem-l2 encoders: the generalised mean of the last feature map, L2-normalised inside the graph.

SOTA: José Miguel Cano Santín 2019, CC BY 4.0.
"""

import numpy as np
import pytest

from conftest import SOTA_LABELS, sota_path
from fastvg.vision.efficientnet_lite import EFFICIENTNET_LITE, GEM_P
from fastvg.vision.encoders import available_encoders, load_encoder
from fastvg.vision.onnx_backend import is_model_of
from fastvg.vision.preprocess import load_image

pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def frames(sota) -> list[np.ndarray]:
    return [load_image(sota_path(lbl, 3)) for lbl in SOTA_LABELS[:6]]


def test_every_gem_l2_variant_is_listed_with_its_own_spec():
    names = set(available_encoders())
    for i in (0, 1, 2):
        base = f"efficientnet-lite{i}-gem-l2"
        assert {base, f"{base}-flip", f"{base}-int8", f"{base}-int8-flip"} <= names
        spec = EFFICIENTNET_LITE[base]
        assert spec.l2 and spec.gem_p == GEM_P and spec.architecture == f"efficientnet-lite{i}"
        assert not EFFICIENTNET_LITE[f"efficientnet-lite{i}-gem"].l2
    assert not any("l2" in n and "sqrt" in n for n in names)


def test_onnx_gem_l2_is_the_normalised_gem_in_a_graph_of_its_own(frames):
    enc = load_encoder("efficientnet-lite0-gem-l2")
    gem = load_encoder("efficientnet-lite0-gem")
    got, want = enc.encode(frames), gem.encode(frames)
    assert enc.name == "efficientnet-lite0-gem-l2" and enc.dim == 1280
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(got, want / np.linalg.norm(want, axis=1, keepdims=True), atol=1e-5, rtol=0)
    torch_got = load_encoder("efficientnet-lite0-gem-l2", backend="torch").encode(frames)
    np.testing.assert_allclose(got, torch_got, atol=1e-5, rtol=0)
    # its own file: an average-pooled or plain -gem graph never serves -gem-l2's features, nor the reverse
    assert enc.model_path != gem.model_path and is_model_of(enc.model_path, "efficientnet-lite0-gem-l2")
    assert not is_model_of(enc.model_path, "efficientnet-lite0-gem")


def test_int8_gem_l2_is_normalised_and_close_to_the_float_one(frames):
    a = load_encoder("efficientnet-lite0-gem-l2").encode(frames)
    b = load_encoder("efficientnet-lite0-gem-l2-int8").encode(frames)
    np.testing.assert_allclose(np.linalg.norm(b, axis=1), 1.0, atol=1e-4)
    # the int8 -gem bound of test_gem_encoder.py (0.98 on this machine's SOTA frames, recipe 2)
    assert np.min(np.sum(a * b, axis=1)) > 0.75
