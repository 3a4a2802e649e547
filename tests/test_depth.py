"""The depth background filter (SPEC 2.1) on generated frames with synthetic depth maps (no data needed)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import generated_path

from fastvg.errors import InvalidImageError
from fastvg.vision.depth import (
    DEFAULT_FAR_M,
    DEFAULT_NEAR_M,
    DepthFilter,
    depth_in_metres,
)
from fastvg.vision.preprocess import load_image

WHITE = np.array([255, 255, 255], dtype=np.uint8)


def disc(h: int, w: int, cy: float, cx: float, r: float) -> np.ndarray:
    """Boolean disc mask."""
    yy, xx = np.mgrid[0:h, 0:w]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r**2


def scene_depth_mm(mask: np.ndarray, near_mm: int = 850, far_mm: int = 1500) -> np.ndarray:
    """A synthetic Kinect depth map: the object (mask) at near_mm, the table/wall behind at far_mm."""
    return np.where(mask, near_mm, far_mm).astype(np.uint16)


@pytest.fixture(scope="module")
def apple() -> np.ndarray:
    return load_image(generated_path("apple", 3))  # any photo with a background that is not white


def test_defaults_are_the_thesis_range() -> None:
    f = DepthFilter()
    assert (f.near, f.far, f.dx, f.dy, f.scale) == (0.7, 1.0, 0, 0, 1.0)
    assert (DEFAULT_NEAR_M, DEFAULT_FAR_M) == (0.7, 1.0)


def test_keeps_the_object_and_paints_the_background_white(apple) -> None:
    h, w = apple.shape[:2]
    obj = disc(h, w, h / 2, w / 2, 60)
    out = DepthFilter().apply(apple, scene_depth_mm(obj))
    assert out.shape == apple.shape and out.dtype == np.uint8
    np.testing.assert_array_equal(out[obj], apple[obj])
    assert (out[~obj] == WHITE).all()
    assert not (apple[~obj] == WHITE).all(), "the background is not white: the input frame is untouched"


def test_millimetres_and_metres_give_the_same_mask(apple) -> None:
    h, w = apple.shape[:2]
    mm = scene_depth_mm(disc(h, w, 100, 120, 40))
    metres = mm.astype(np.float32) / 1000.0
    f = DepthFilter()
    np.testing.assert_array_equal(f.mask(mm, h, w), f.mask(metres, h, w))
    assert f.mask(mm, h, w).sum() == disc(h, w, 100, 120, 40).sum()


def test_range_bounds_are_inclusive_and_missing_depth_is_background() -> None:
    depth = np.array([[0, 699, 700, 850, 1000, 1001, 4000, 0]] * 16, dtype=np.uint16)
    keep = DepthFilter().mask(depth, 16, 8)[0]
    assert keep.tolist() == [False, False, True, True, True, False, False, False]
    metres = np.array([[np.nan, np.inf, -1.0, 0.0, 0.7, 0.95, 1.0, 1.2]] * 16, dtype=np.float32)
    keep = DepthFilter().mask(metres, 16, 8)[0]
    assert keep.tolist() == [False, False, False, False, True, True, True, False]
    assert np.isnan(depth_in_metres(np.zeros((2, 2), np.uint16))).all()


def test_custom_range(apple) -> None:
    h, w = apple.shape[:2]
    ramp = np.tile(np.linspace(500, 2000, w).astype(np.uint16), (h, 1))  # depth grows left to right
    keep = DepthFilter(near=1.2, far=1.5).mask(ramp, h, w)
    metres = ramp / 1000.0
    np.testing.assert_array_equal(keep, (metres >= 1.2) & (metres <= 1.5))


def test_offset_correction_realigns_a_shifted_depth_map(apple) -> None:
    """The Kinect's depth camera sees the object shifted; (dx, dy) moves the depth map back over it."""
    h, w = apple.shape[:2]
    obj = disc(h, w, 112, 112, 50)
    shifted = scene_depth_mm(disc(h, w, 112 + 7, 112 - 12, 50))  # depth sees it 12 px left, 7 px down
    uncorrected = DepthFilter().mask(shifted, h, w)
    corrected = DepthFilter(dx=12, dy=-7).mask(shifted, h, w)
    assert (uncorrected != obj).sum() > 1000, "without correction the filter cuts the object"
    np.testing.assert_array_equal(corrected, obj)
    out = DepthFilter(dx=12, dy=-7).apply(apple, shifted)
    np.testing.assert_array_equal(out[obj], apple[obj])


def test_pixels_the_shifted_map_does_not_cover_are_background() -> None:
    depth = np.full((20, 30), 800, dtype=np.uint16)  # everything in range
    keep = DepthFilter(dx=5, dy=3).mask(depth, 20, 30)
    assert not keep[:3].any() and not keep[:, :5].any()
    assert keep[3:, 5:].all()


def test_depth_of_another_resolution_is_resized(apple) -> None:
    """A 640 x 480 Kinect depth map over a 224 x 224 colour frame (and a half-size one)."""
    h, w = apple.shape[:2]
    for dh, dw in ((480, 640), (112, 112)):
        depth = scene_depth_mm(disc(dh, dw, dh / 2, dw / 2, min(dh, dw) / 4))
        keep = DepthFilter().mask(depth, h, w)
        yy, xx = np.mgrid[0:h, 0:w]
        expected = ((yy + 0.5) / h - 0.5) ** 2 * dh**2 + ((xx + 0.5) / w - 0.5) ** 2 * dw**2 <= (min(dh, dw) / 4) ** 2
        assert (keep != expected).mean() < 0.01


def test_scale_magnifies_about_the_centre() -> None:
    h = w = 201
    depth = scene_depth_mm(disc(h, w, 100, 100, 20))
    keep = DepthFilter(scale=2.0).mask(depth, h, w)
    iou = (keep & disc(h, w, 100, 100, 40)).sum() / (keep | disc(h, w, 100, 100, 40)).sum()
    assert iou > 0.95


def test_bad_parameters_and_inputs_are_refused(apple) -> None:
    with pytest.raises(ValueError, match="near < far"):
        DepthFilter(near=1.0, far=0.7)
    with pytest.raises(ValueError, match="scale"):
        DepthFilter(scale=0)
    with pytest.raises(InvalidImageError, match="uint16 millimetres or float metres"):
        DepthFilter().apply(apple, np.zeros((224, 224), dtype=bool))
    with pytest.raises(InvalidImageError, match=r"\(height, width\)"):
        DepthFilter().apply(apple, np.zeros((224, 224, 3), dtype=np.uint16))
