"""Teach-time views: each view is what its name says, the size of the frame, from the frame alone."""

import numpy as np
import pytest
from PIL import Image

from fastvg.vision.views import is_view_name, make_view, make_views


def _frame(h: int = 60, w: int = 80) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


def _pil_resize(crop: np.ndarray, h: int, w: int) -> np.ndarray:
    return np.asarray(Image.fromarray(np.ascontiguousarray(crop)).resize((w, h), Image.Resampling.BILINEAR))


def test_orig_and_flip():
    f = _frame()
    assert np.array_equal(make_view(f, "orig"), f)
    assert np.array_equal(make_view(f, "flip"), f[:, ::-1])
    assert np.array_equal(make_view(make_view(f, "flip"), "flip"), f)


def test_centre_crop_is_the_centred_window_resized_back():
    f = _frame()
    got = make_view(f, "c80")
    assert got.shape == f.shape and got.dtype == np.uint8
    assert np.array_equal(got, _pil_resize(f[6:54, 8:72], 60, 80))  # 48 x 64 window, centred
    assert np.array_equal(make_view(f, "fc80"), got[:, ::-1])


@pytest.mark.parametrize(
    "name,rows,cols",
    [
        ("tl", slice(0, 48), slice(0, 64)),
        ("tr", slice(0, 48), slice(16, 80)),
        ("bl", slice(12, 60), slice(0, 64)),
        ("br", slice(12, 60), slice(16, 80)),
    ],
)
def test_corner_crops(name, rows, cols):
    f = _frame()
    assert np.array_equal(make_view(f, name), _pil_resize(f[rows, cols], 60, 80))


def test_a_constant_frame_stays_constant_in_every_view():
    f = np.full((50, 50, 3), 77, dtype=np.uint8)
    for v in make_views(f, ("orig", "flip", "c80", "fc60", "tl", "br")):
        assert v.shape == f.shape and np.all(v == 77)


def test_unknown_views_are_refused():
    assert is_view_name("c80") and is_view_name("flip") and not is_view_name("c5") and not is_view_name("zoom")
    with pytest.raises(ValueError, match="unknown view"):
        make_view(_frame(), "zoom")
