"""Omniglot loaders (npz and the official zip layout) and the Conv-4 encoder: real data from ../shared."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from conftest import OMNIGLOT

from fastvg.errors import DatasetError, FastvgError, UnknownEncoderError


@pytest.fixture(scope="module")
def omniglot():
    if not (OMNIGLOT / "images_background.npz").is_file():
        pytest.skip(f"Omniglot not found at {OMNIGLOT}")
    return OMNIGLOT


@pytest.fixture(scope="module")
def small1(omniglot):
    from fastvg.experiments.omniglot import load_omniglot_zip

    return load_omniglot_zip(omniglot / "images_background_small1.zip")


def test_npz_loader_shapes_ids_and_names(omniglot):
    from fastvg.experiments.omniglot import load_omniglot

    ev = load_omniglot(omniglot, "evaluation", limit=30)
    assert ev.images.shape == (30, 20, 28, 28) and ev.images.dtype == np.uint8
    assert ev.char_ids[0] == 965 and ev.names[0] == "Angelic/character01"
    assert ev.alphabets[0] == "Angelic"
    # ink is dark on white paper, and every character has some ink
    assert np.median(ev.images) == 255
    assert (ev.images.reshape(30 * 20, -1).min(axis=1) < 128).all()


def test_zip_loader_reads_the_official_layout_and_matches_the_npz(omniglot, small1):
    from fastvg.experiments.omniglot import load_omniglot_npz

    assert len(small1) == 136 and small1.images.shape[1:] == (20, 28, 28)
    assert small1.names[0] == "Balinese/character01" and small1.char_ids[0] == 108
    assert sorted(set(small1.alphabets)) == ["Balinese", "Early_Aramaic", "Greek", "Korean", "Latin"]
    bg = load_omniglot_npz(omniglot / "images_background.npz", limit=int(small1.char_ids.max()))
    # same characters, same drawers, same pixels after the same resize
    np.testing.assert_array_equal(small1.images, bg.images[small1.char_ids - 1])


def test_zip_loader_second_small_set_and_unpacked_folder(omniglot, small1, tmp_path):
    from fastvg.experiments.omniglot import load_omniglot_zip

    small2 = load_omniglot_zip(omniglot / "images_background_small2.zip")
    assert "Tagalog" in small2.alphabets and "Balinese" not in small2.alphabets
    # Greek and Latin are in both small sets: the same characters
    greek1 = [i for i, a in zip(small1.char_ids, small1.alphabets) if a == "Greek"]
    greek2 = [i for i, a in zip(small2.char_ids, small2.alphabets) if a == "Greek"]
    assert greek1 == greek2 and len(greek1) == 24
    with zipfile.ZipFile(omniglot / "images_background_small1.zip") as z:
        members = [m for m in z.namelist() if "/Latin/character0" in m]
        z.extractall(tmp_path, members)
    unpacked = load_omniglot_zip(tmp_path / "images_background_small1")
    assert unpacked.names[0] == "Latin/character01" and len(unpacked) == 9
    latin = [i for i, n in enumerate(small1.names) if n.startswith("Latin/character0")]
    np.testing.assert_array_equal(unpacked.images, small1.images[latin])


def test_loader_errors_say_what_to_do(tmp_path):
    from fastvg.experiments.omniglot import load_omniglot

    with pytest.raises(DatasetError, match="images_background.npz or images_background.zip"):
        load_omniglot(tmp_path, "background")
    (tmp_path / "x.zip").write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="official release layout"):
        load_omniglot(tmp_path / "x.zip", "background")


def test_conv4_trains_saves_with_checksum_and_reloads_by_name(small1, tmp_path, monkeypatch):
    from fastvg.vision import conv4
    from fastvg.vision.encoders import Encoder, load_encoder
    from fastvg.experiments.omniglot import train_omniglot_encoder

    monkeypatch.setenv("FASTVG_CACHE", str(tmp_path))
    with pytest.raises(UnknownEncoderError, match="fastvg experiment 1"):
        conv4.load_conv4("conv4-omniglot")
    small1.images = small1.images[:8]
    small1.names = small1.names[:8]
    enc, report = train_omniglot_encoder(small1, time_budget_s=60, max_epochs=2, seed=0)
    assert report.steps == 6 and np.isfinite(report.loss) and enc.meta["classes"] == 8  # 160 images, batch 64
    path = conv4.CONV4_SPECS["conv4-omniglot"].checkpoint_path()
    assert path.is_file() and (path.parent / (path.name + ".sha256")).read_text().split()[0] == enc.sha256
    loaded = load_encoder("conv4-omniglot", backend="torch", cache_dir=tmp_path)
    assert isinstance(loaded, Encoder) and loaded.dim == 64 and loaded.name == "conv4-omniglot"
    chars = small1.images[:3].reshape(-1, 28, 28)
    a, b = enc.encode(chars), loaded.encode(list(chars))
    assert a.shape == (60, 64) and a.dtype == np.float32
    np.testing.assert_allclose(a, b, atol=1e-5)
    # any RGB frame is accepted (greyscale, resized to 28 x 28)
    rgb = np.repeat(np.kron(chars[0], np.ones((4, 4), dtype=np.uint8))[..., None], 3, axis=2)
    assert loaded.encode([rgb]).shape == (1, 64)
    # a tampered checkpoint is refused
    path.write_bytes(path.read_bytes() + b"x")
    with pytest.raises(FastvgError, match="checksum"):
        conv4.load_conv4("conv4-omniglot", tmp_path)
