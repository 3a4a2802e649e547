"""Phone photos: the EXIF orientation tag is honoured, as browsers and photo viewers do."""

import io

import numpy as np
import pytest
from PIL import Image, ImageOps

from fastvg.vision.preprocess import decode_image, upright


def _photo(orientation: int, fmt: str = "JPEG") -> bytes:
    """A 64 x 40 image with a distinct corner, tagged with the given EXIF orientation."""
    rgb = np.zeros((40, 64, 3), np.uint8)
    rgb[:10, :16] = (255, 0, 0)  # red top-left block
    rgb[30:, 48:] = (0, 0, 255)
    img = Image.fromarray(rgb)
    exif = Image.Exif()
    exif[0x0112] = orientation
    buf = io.BytesIO()
    img.save(buf, fmt, exif=exif.tobytes(), **({"quality": 95} if fmt == "JPEG" else {}))
    return buf.getvalue()


@pytest.mark.parametrize("orientation", range(1, 9))
def test_decode_turns_the_pixels_as_pillow_and_browsers_do(orientation: int) -> None:
    data = _photo(orientation)
    want = np.asarray(ImageOps.exif_transpose(Image.open(io.BytesIO(data))).convert("RGB"))
    got = decode_image(data, max_side=None)
    assert got.shape == want.shape
    assert np.abs(got.astype(int) - want.astype(int)).max() <= 1
    assert got.flags["C_CONTIGUOUS"]


def test_sideways_phone_photo_comes_out_portrait() -> None:
    got = decode_image(_photo(6), max_side=None)  # held upright: stored landscape, shown portrait
    assert got.shape[:2] == (64, 40)


def test_untagged_and_png_images_are_unchanged() -> None:
    frame = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    assert upright(frame, 1) is frame
    assert upright(frame, 0) is frame
    png = decode_image(_photo(1, "PNG"), max_side=None)
    assert png.shape[:2] == (40, 64)
