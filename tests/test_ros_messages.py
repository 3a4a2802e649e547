"""sensor_msgs/Image <-> numpy without ROS (messages are duck-typed), on real SOTA frames.

SOTA images: Cano Santín 2019, CC BY 4.0.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import sota_path

from fastvg.dialogue.policy import Prediction
from fastvg.errors import InvalidImageError
from fastvg.interfaces.ros_messages import (
    COLOUR_ENCODINGS,
    depth_to_array,
    depth_to_fields,
    header_info,
    image_to_rgb,
    recognition_json,
    rgb_to_fields,
)
from fastvg.vision.preprocess import load_image

pytestmark = pytest.mark.ros


def msg(**fields) -> SimpleNamespace:
    return SimpleNamespace(**fields)


@pytest.fixture(scope="module")
def banana(sota) -> np.ndarray:
    return load_image(sota_path("banana", 7))


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8"])
def test_colour_round_trip(banana, encoding) -> None:
    m = msg(**rgb_to_fields(banana, encoding))
    assert m.step == banana.shape[1] * 3
    np.testing.assert_array_equal(image_to_rgb(m), banana)


def test_bgr8_really_is_swapped(banana) -> None:
    fields = rgb_to_fields(banana, "bgr8")
    as_rgb = image_to_rgb(msg(**{**fields, "encoding": "rgb8"}))
    np.testing.assert_array_equal(as_rgb, banana[:, :, ::-1])
    assert not np.array_equal(as_rgb, banana)


def test_mono8_becomes_grey_rgb(banana) -> None:
    grey = banana[:, :, 1]
    m = msg(
        height=grey.shape[0],
        width=grey.shape[1],
        encoding="mono8",
        is_bigendian=0,
        step=grey.shape[1],
        data=grey.tobytes(),
    )
    out = image_to_rgb(m)
    assert out.shape == banana.shape
    for c in range(3):
        np.testing.assert_array_equal(out[:, :, c], grey)


def test_row_padding_is_skipped(banana) -> None:
    h, w, _ = banana.shape
    step = w * 3 + 13
    rows = np.zeros((h, step), dtype=np.uint8)
    rows[:, : w * 3] = banana.reshape(h, w * 3)
    rows[:, w * 3 :] = 77
    m = msg(height=h, width=w, encoding="rgb8", is_bigendian=0, step=step, data=rows.tobytes())
    np.testing.assert_array_equal(image_to_rgb(m), banana)


@pytest.mark.parametrize("encoding,order", [("rgba8", [0, 1, 2]), ("bgra8", [2, 1, 0]), ("8UC4", [2, 1, 0])])
def test_alpha_is_dropped(banana, encoding, order) -> None:
    h, w, _ = banana.shape
    px = np.concatenate([banana[:, :, order], np.full((h, w, 1), 9, np.uint8)], axis=2)
    m = msg(height=h, width=w, encoding=encoding, is_bigendian=0, step=w * 4, data=px.tobytes())
    np.testing.assert_array_equal(image_to_rgb(m), banana)


@pytest.mark.parametrize("bigendian", [0, 1])
def test_16_bit_colour_keeps_the_high_byte(banana, bigendian) -> None:
    h, w, _ = banana.shape
    px16 = banana.astype(np.uint16) * 256 + 0x55
    data = px16.astype(">u2" if bigendian else "<u2").tobytes()
    m = msg(height=h, width=w, encoding="rgb16", is_bigendian=bigendian, step=w * 6, data=data)
    np.testing.assert_array_equal(image_to_rgb(m), banana)


def mosaic(rgb: np.ndarray, pattern: str) -> np.ndarray:
    """A Bayer mosaic of an RGB image, pattern like "rggb" (row 0: r g, row 1: g b)."""
    idx = {"r": 0, "g": 1, "b": 2}
    raw = np.empty(rgb.shape[:2], np.uint8)
    for k, ch in enumerate(pattern):
        dy, dx = divmod(k, 2)
        raw[dy::2, dx::2] = rgb[dy::2, dx::2, idx[ch]]
    return raw


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_patterns_demosaic_to_the_right_colours(banana, pattern) -> None:
    h, w, _ = banana.shape
    raw = mosaic(banana, pattern)
    m = msg(height=h, width=w, encoding=f"bayer_{pattern}8", is_bigendian=0, step=w, data=raw.tobytes())
    out = image_to_rgb(m).astype(np.int16)
    err = np.abs(out - banana.astype(np.int16))[2:-2, 2:-2].mean()
    swapped = np.abs(out[:, :, ::-1] - banana.astype(np.int16))[2:-2, 2:-2].mean()
    assert err < 6.0, f"{pattern}: mean error {err:.1f}"
    assert swapped > 2 * err, "red and blue must not be swapped"


@pytest.mark.parametrize("dtype", [np.uint16, np.float32])
@pytest.mark.parametrize("bigendian", [0, 1])
def test_depth_round_trip(dtype, bigendian) -> None:
    rng = np.random.default_rng(0)
    depth = rng.integers(0, 4000, size=(48, 64)).astype(dtype)
    if dtype == np.float32:
        depth = depth / 1000.0
        depth = depth.astype(np.float32)
        depth[0, 0] = np.nan
    fields = depth_to_fields(depth)
    assert fields["encoding"] == ("16UC1" if dtype == np.uint16 else "32FC1")
    if bigendian:
        fields["data"] = depth.astype(depth.dtype.newbyteorder(">")).tobytes()
        fields["is_bigendian"] = 1
    out = depth_to_array(msg(**fields))
    assert out.dtype == dtype and out.shape == depth.shape
    np.testing.assert_array_equal(out, depth)


def test_unsupported_and_broken_messages_say_what_to_do(banana) -> None:
    fields = rgb_to_fields(banana)
    with pytest.raises(InvalidImageError, match="yuv422.*not supported.*rgb8"):
        image_to_rgb(msg(**{**fields, "encoding": "yuv422"}))
    with pytest.raises(InvalidImageError, match="truncated"):
        image_to_rgb(msg(**{**fields, "data": fields["data"][:1000]}))
    with pytest.raises(InvalidImageError, match="empty"):
        image_to_rgb(msg(**{**fields, "height": 0, "data": b""}))
    with pytest.raises(InvalidImageError, match="16UC1.*32FC1"):
        depth_to_array(msg(**fields))
    assert "rgb8" in COLOUR_ENCODINGS and "bayer_grbg8" in COLOUR_ENCODINGS


def test_header_info_and_recognition_json() -> None:
    m = msg(header=msg(seq=4, stamp=msg(secs=12, nsecs=500_000_000), frame_id="camera_rgb_optical_frame"))
    info = header_info(m)
    assert info == {"seq": 4, "stamp": 12.5, "frame_id": "camera_rgb_optical_frame"}
    assert header_info(msg()) == {}
    payload = json.loads(
        recognition_json([Prediction("apple", 0.9, "sure"), Prediction("banana", 0.1, "unknown")], info, top=1)
    )
    assert payload == {
        "label": "apple",
        "score": 0.9,
        "tier": "sure",
        "predictions": [{"label": "apple", "score": 0.9, "tier": "sure"}],
        "frame": info,
    }
    assert json.loads(recognition_json([], None)) == {
        "label": None,
        "score": None,
        "tier": None,
        "predictions": [],
        "frame": None,
    }
