"""Cut-out objects (images with transparent pixels) in composed scenes: pasted by their alpha, boxed tight."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from fastvg.errors import InvalidImageError
from fastvg.experiments.scenes import ALONE_SCALE, SCENE_SIZE, alone, compose_scene, load_object
from fastvg.vision.preprocess import load_cutout


def _disc(tmp_path, name: str = "disc.png", colour=(200, 30, 30)) -> tuple:
    """An 80 x 60 RGBA PNG: an opaque disc of radius 20 at (30, 40), transparent around it."""
    yy, xx = np.mgrid[0:60, 0:80]
    rgba = np.zeros((60, 80, 4), np.uint8)
    rgba[..., :3] = colour
    rgba[..., 3] = ((yy - 30) ** 2 + (xx - 40) ** 2 < 20**2) * 255
    path = tmp_path / name
    Image.fromarray(rgba, "RGBA").save(path)
    return path, rgba


def test_load_cutout_keeps_the_straight_alpha_and_says_none_for_opaque_images(tmp_path):
    path, rgba = _disc(tmp_path)
    got = load_cutout(path)
    assert got is not None and got.shape == (60, 80, 4) and np.array_equal(got, rgba)
    opaque = tmp_path / "opaque.png"
    Image.new("RGBA", (16, 16), (1, 2, 3, 255)).save(opaque)
    Image.new("RGB", (16, 16), (1, 2, 3)).save(tmp_path / "rgb.png")
    assert load_cutout(opaque) is None and load_cutout(tmp_path / "rgb.png") is None
    (tmp_path / "bad.png").write_bytes(b"not an image")
    with pytest.raises(InvalidImageError):
        load_cutout(tmp_path / "bad.png")
    unusable: list = []
    assert load_object(tmp_path / "bad.png", unusable) is None and unusable[0][0] == tmp_path / "bad.png"
    assert load_object(tmp_path / "rgb.png", unusable).shape == (16, 16, 3)


def test_a_cutout_stands_on_the_scene_background_and_its_box_fits_it(tmp_path):
    _, rgba = _disc(tmp_path)
    photo = np.full((60, 80, 3), 90, np.uint8)
    sc = compose_scene([("disc", rgba, "d.png"), ("photo", photo, "p.png")], np.random.default_rng(4), kind="plain")
    disc, pasted = sc.objects
    x0, y0, x1, y1 = disc.box
    assert (x1 - x0) / (y1 - y0) == pytest.approx(1.0, abs=0.1)  # the disc's box, not its 80 x 60 picture's
    corner = sc.image[y0 + 1, x0 + 1].astype(int)  # inside the box, outside the disc: the background shows
    assert abs(corner - sc.image[0, 0].astype(int)).max() < 30
    assert sc.image[(y0 + y1) // 2, (x0 + x1) // 2].tolist() == [200, 30, 30]
    w = pasted.box[2] - pasted.box[0]
    assert w / (pasted.box[3] - pasted.box[1]) == pytest.approx(80 / 60, abs=0.1)  # a photo keeps its whole box


def test_a_cutout_alone_is_a_camera_frame_of_it_and_a_photo_is_left_as_it_is(tmp_path):
    _, rgba = _disc(tmp_path)
    frame = alone(rgba, np.random.default_rng(0))
    assert frame.shape == (SCENE_SIZE[1], SCENE_SIZE[0], 3)
    red = (frame[..., 0] > 150) & (frame[..., 1] < 80)
    cols = np.flatnonzero(red.any(axis=0))
    assert ALONE_SCALE[0] * SCENE_SIZE[0] * 0.45 <= cols[-1] - cols[0] <= ALONE_SCALE[1] * SCENE_SIZE[0]
    photo = np.zeros((5, 5, 3), np.uint8)
    assert alone(photo, np.random.default_rng(0)) is photo
