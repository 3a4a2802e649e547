"""The packaged ImageNet weights are real, features have the documented shape, preprocessing is the encoder's."""

import numpy as np
import pytest

from conftest import generated_path, sota_path
from fastvg.errors import UnknownEncoderError
from fastvg.vision.encoders import available_encoders, load_encoder
from fastvg.vision.preprocess import load_image


def test_sota_apple_is_granny_smith(sota):
    enc = load_encoder("efficientnet-lite0", backend="torch")
    logits = enc.imagenet_logits([load_image(sota_path("apple", 0))])
    assert int(np.argmax(logits[0])) == 948  # ImageNet class 948: Granny Smith


def test_features_shape_and_batching(encoder):
    frames = [load_image(generated_path("banana", i)) for i in range(3)]
    one = encoder.encode(frames[:1])
    three = encoder.encode(frames)
    assert encoder.dim == 1280 and three.shape == (3, 1280) and three.dtype == np.float32
    np.testing.assert_allclose(one[0], three[0], atol=1e-4)
    assert np.all(np.isfinite(three)) and three.std() > 0


def test_any_frame_size_is_resized_by_the_encoder(sota, encoder):
    frame = load_image(sota_path("cup", 0))
    big = np.kron(frame, np.ones((2, 2, 1), dtype=np.uint8))  # 448 x 448, same picture
    a, b = encoder.encode([frame, big])
    cos = float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))
    assert cos > 0.95


@pytest.mark.parametrize("name", ["efficientnet-lite1", "efficientnet-lite2"])
def test_bigger_variants_load_their_own_weights(sota, name):
    enc = load_encoder(name, backend="torch")
    assert enc.name == name and enc.dim == 1280
    logits = enc.imagenet_logits([load_image(sota_path("apple", 0))])
    assert int(np.argmax(logits[0])) == 948


def test_unknown_encoder_is_a_clear_error():
    with pytest.raises(UnknownEncoderError, match="choose one of"):
        load_encoder("vgg16")
    assert "efficientnet-lite0" in available_encoders()


def test_flip_tta_encoder_is_mirror_invariant_and_named_apart(encoder):
    flip = load_encoder("efficientnet-lite0-flip")
    img = load_image(generated_path("shoe", 3))
    mirrored = np.ascontiguousarray(img[:, ::-1])
    a, b = flip.encode([img, mirrored])
    np.testing.assert_allclose(a, b, atol=1e-5)
    assert flip.name == "efficientnet-lite0-flip" != encoder.name and flip.dim == 1280
    base = encoder.encode([img, mirrored])
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    np.testing.assert_allclose(a, base.mean(axis=0), atol=1e-4)


def test_a_factory_may_load_the_encoder_it_is_built_on() -> None:
    """load_encoder holds its cache lock while a factory runs; a factory that loads another encoder must not hang."""
    import threading

    from fastvg.vision.encoders import ENCODERS, register_encoder

    def make(backend: str = "torch", **options: object):
        return load_encoder("colour-histogram")

    register_encoder("test-composite", make)
    try:
        done: list[object] = []
        t = threading.Thread(target=lambda: done.append(load_encoder("test-composite")), daemon=True)
        t.start()
        t.join(30)
        assert done, "load_encoder deadlocked on a factory that calls it"
    finally:
        ENCODERS.unregister("test-composite")
