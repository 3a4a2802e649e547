"""int8 EfficientNet-Lite: calibrated on generated frames, features close to the float ones, cached apart."""

import numpy as np
import pytest

from conftest import SOTA_LABELS, sota_path
from fastvg.vision.encoders import available_encoders, load_encoder
from fastvg.vision.preprocess import load_image
from fastvg.vision.quantise import calibration_frames, ensure_quantised_model, quantise_recipe

pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def int8():
    return load_encoder("efficientnet-lite0-int8")


def test_calibration_frames_are_generated_from_a_seed():
    a, b = calibration_frames(4), calibration_frames(4)
    assert len(a) == 4 and all(f.shape == (224, 224, 3) and f.dtype == np.uint8 for f in a)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], calibration_frames(4, seed=1)[0])
    assert all(f.std() > 10 for f in a)  # images with content, not flat fields


def test_names_never_mix_with_the_float_encoder(int8):
    assert int8.name == "efficientnet-lite0-int8" and int8.dim == 1280
    assert {"efficientnet-lite0-int8", "efficientnet-lite2-int8", "efficientnet-lite2-int8-flip"} <= set(
        available_encoders()
    )
    assert load_encoder("efficientnet-lite0-int8") is int8  # loaded once per process


def test_the_quantised_model_is_cached_and_reused(int8):
    path = ensure_quantised_model(int8.spec)
    assert path == int8.model_path and path.is_file() and quantise_recipe() in path.name
    assert path.with_name(path.name + ".sha256").is_file()


def test_int8_features_are_close_to_the_float_ones_on_sota(sota, int8):
    """SOTA: José Miguel Cano Santín 2019, CC BY 4.0."""
    frames = [load_image(sota_path(lbl, 3)) for lbl in SOTA_LABELS]
    a = load_encoder("efficientnet-lite0").encode(frames)
    b = int8.encode(frames)
    cos = np.sum(a * b, axis=1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    # with 7-bit weights (reduce_range, recipe 2) on a CPU without VNNI: min 0.954, mean 0.975 (recipe 1,
    # 8-bit weights, gave a min of 0.76 on such a CPU: the saturating kernel)
    assert cos.min() > 0.94 and cos.mean() > 0.96, cos
    # the float encoder's nearest SOTA label is the int8 encoder's for every image
    an, bn = a / np.linalg.norm(a, axis=1, keepdims=True), b / np.linalg.norm(b, axis=1, keepdims=True)
    assert np.array_equal(np.argmax(bn @ an.T, axis=1), np.arange(len(frames)))


def test_apple0_is_still_granny_smith(sota, int8):
    """The packaged classifier on the int8 features: SOTA's apple0 is ImageNet class 948, Granny Smith."""
    from fastvg.vision.efficientnet_lite import EFFICIENTNET_LITE, load_torch_model

    fc = load_torch_model(EFFICIENTNET_LITE["efficientnet-lite0"])._fc
    feats = int8.encode([load_image(sota / "apple" / "apple0.png")])
    logits = feats @ fc.weight.detach().numpy().T + fc.bias.detach().numpy()
    assert int(np.argmax(logits[0])) == 948


def test_torch_backend_is_refused():
    from fastvg.errors import UnknownEncoderError

    with pytest.raises(UnknownEncoderError, match="ONNX Runtime only"):
        load_encoder("efficientnet-lite0-int8", backend="torch")
