"""The -sqrt encoders: the base encoder's features under the power transform, before the mirror average."""

import numpy as np

from conftest import generated_image
from fastvg.vision.encoders import available_encoders, load_encoder


def _frames() -> list[np.ndarray]:
    return [generated_image(lbl, i) for lbl in ("red", "blue") for i in range(2)]


def test_sqrt_features_are_the_square_root_of_the_base_features():
    frames = _frames()
    base = load_encoder("efficientnet-lite0").encode(frames)
    enc = load_encoder("efficientnet-lite0-sqrt")
    assert enc.name == "efficientnet-lite0-sqrt" and enc.dim == 1280
    assert np.allclose(enc.encode(frames), np.sqrt(base), atol=1e-5)


def test_sqrt_flip_is_the_mirror_average_of_the_sqrt_features():
    frames = _frames()
    mirrored = [np.ascontiguousarray(f[:, ::-1]) for f in frames]
    s = np.sqrt(load_encoder("efficientnet-lite0").encode(frames + mirrored))
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    want = (s[: len(frames)] + s[len(frames) :]) / 2
    enc = load_encoder("efficientnet-lite0-sqrt-flip")
    assert enc.name == "efficientnet-lite0-sqrt-flip"
    assert np.allclose(enc.encode(frames), want, atol=1e-5)


def test_every_variant_is_listed():
    names = set(available_encoders())
    assert {"efficientnet-lite2-int8-sqrt-flip", "efficientnet-lite0-sqrt", "efficientnet-lite1-int8-sqrt"} <= names


def test_int8_sqrt_is_the_square_root_of_the_int8_features():
    frames = _frames()
    base = load_encoder("efficientnet-lite0-int8").encode(frames)
    enc = load_encoder("efficientnet-lite0-int8-sqrt")
    assert enc.name == "efficientnet-lite0-int8-sqrt"
    assert np.allclose(enc.encode(frames), np.sqrt(base), atol=1e-5)
