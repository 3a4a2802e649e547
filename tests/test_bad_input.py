"""The bad-input corpus, made at test time from SOTA images: broken and odd images, odd labels.

Truncated and corrupt PNG/JPEG, zero-byte and non-image files, 1 x 1 images,
20,000 x 20,000 decompression bombs (refused), greyscale / RGBA / 16-bit /
palette / CMYK images (accepted, converted to RGB); labels that are empty, huge,
path-like, hold control characters, right-to-left or emoji text. Through the
Python API, `fastvg chat` (/show and teach) and `fastvg memory import`: each
case is accepted or refused with a clear message, never a traceback, and the
store stays intact (`fastvg memory check` exits 0). The HTTP API's share is in
test_server_exposure.py.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import robustness

from fastvg.errors import FastvgError, InvalidImageError, InvalidLabelError
from fastvg.memory.labels import normalise_label
from fastvg.vision.preprocess import MAX_PIXELS, load_image


@pytest.fixture(scope="module")
def corpus(sota):
    return robustness.shared_corpus()


@pytest.fixture(scope="module")
def launcher(sota, plumbing_env_module):  # the fork server and its children run the colour-histogram encoder
    return robustness.shared_fork_launcher()


def _assert_clean(fig: robustness.BadInputFigures, corpus) -> None:
    assert fig.failures == []
    assert fig.tried >= len(corpus)
    assert fig.accepted > 0 and fig.refused > 0


def test_corpus_is_what_it_claims(corpus):
    by = {c.name: c for c in corpus}
    assert by["zero-bytes.png"].path.stat().st_size == 0
    assert by["bomb-black-20000.png"].path.stat().st_size < 2_000_000  # cheap to make, huge to decode
    import struct
    import zlib

    data = by["bomb-black-20000.png"].path.read_bytes()
    assert struct.unpack(">II", data[16:24]) == (20000, 20000) and 20000 * 20000 > MAX_PIXELS
    assert data[37:41] == b"IDAT"
    (n,) = struct.unpack(">I", data[33:37])
    assert len(zlib.decompressobj().decompress(data[41 : 41 + n], 1 << 20)) == 1 << 20  # real pixel data
    from PIL import Image

    with Image.open(by["grey-16bit.png"].path) as img:
        assert img.mode.startswith("I")
    assert {c.expect for c in corpus} == {"accept", "refuse", "either"}


def test_each_image_through_the_loader(corpus):
    for case in corpus:
        try:
            frame = load_image(case.path)
        except InvalidImageError as exc:
            assert case.expect != "accept", f"{case.name}: {exc}"
            assert robustness.clear_message(str(exc)) and case.name in str(exc)
        else:
            assert case.expect != "refuse", case.name
            assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
            assert min(frame.shape[:2]) >= 16


def test_converted_images_keep_their_content(corpus):
    by = {c.name: c for c in corpus}
    grey = load_image(by["greyscale.png"].path)
    grey16 = load_image(by["grey-16bit.png"].path)
    assert (grey[..., 0] == grey[..., 1]).all() and (grey[..., 1] == grey[..., 2]).all()
    assert np.abs(grey16.astype(int) - grey.astype(int)).max() <= 1  # 16-bit scaled back to 8
    rgba = load_image(by["rgba.png"].path)
    apple = load_image(robustness.SOTA / "apple" / "apple0.png")
    assert (rgba == apple).all()  # opaque alpha composited away, nothing else changed


@pytest.mark.parametrize("case", robustness.LABEL_CASES, ids=[c.name for c in robustness.LABEL_CASES])
def test_each_label_is_normalised_or_refused_clearly(case):
    try:
        label = normalise_label(case.text)
    except InvalidLabelError as exc:
        assert case.expect != "accept", f"{case.name}: {exc}"
        assert robustness.clear_message(str(exc))
    else:
        assert case.expect != "refuse", f"{case.name} became {label!r}"
        assert "/" not in label and "\\" not in label and not label.startswith(".") and 0 < len(label) <= 64


def test_python_api(tmp_path, corpus, plumbing_encoder):
    fig = robustness.bad_input_api(tmp_path / "m", plumbing_encoder, corpus)
    _assert_clean(fig, corpus)
    from fastvg.memory.store import Memory

    with Memory.open(tmp_path / "m") as mem:
        assert mem.check().ok
        assert not [
            e
            for e in mem.examples()
            if not (tmp_path / "m" / e.image).resolve().is_relative_to((tmp_path / "m" / "images").resolve())
        ]
        assert mem.count("odd_image") == sum(c.expect == "accept" for c in corpus) + sum(
            c.expect == "either" and _loads(c.path) for c in corpus
        )


def _loads(path: Path) -> bool:
    try:
        load_image(path)
    except FastvgError:
        return False
    return True


def test_chat(tmp_path, corpus, launcher):
    fig = robustness.bad_input_chat(tmp_path / "m", launcher, corpus)
    _assert_clean(fig, corpus)


def test_memory_import(tmp_path, corpus, launcher):
    fig = robustness.bad_input_import(tmp_path / "m", launcher, corpus, tmp_path / "trees")
    _assert_clean(fig, corpus)


def test_unreadable_image_message_has_no_python_reprs(tmp_path) -> None:
    """The reason given for a file that is not an image is words, not '<_io.BytesIO object at 0x...>'."""
    from fastvg.errors import InvalidImageError
    from fastvg.vision.preprocess import decode_image

    with pytest.raises(InvalidImageError) as info:
        decode_image(b"root:x:0:0:root:/root:/bin/bash\n" * 20, "passwd")
    message = str(info.value)
    assert "passwd is not a readable image" in message
    assert "0x" not in message and "Error" not in message and "<" not in message
