"""benchmarks/photo_sets.py: the test sets made from SOTA for `fastvg simulate`, on a tiny generated tree."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def photo_sets():
    spec = importlib.util.spec_from_file_location("photo_sets", REPO / "benchmarks" / "photo_sets.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Three labels x 4 images, 64 x 64: a coloured square in the middle of a grey wall."""
    root = tmp_path_factory.mktemp("sota")
    for name, rgb in {"cup": (200, 40, 40), "pen": (40, 200, 40), "box": (40, 40, 200)}.items():
        (root / name).mkdir()
        for i in range(4):
            img = np.full((64, 64, 3), 150, np.uint8)
            img[20:44, 16 + i : 40 + i] = rgb
            Image.fromarray(img).save(root / name / f"{name}{i}.png")
    return root


def pixels(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.int16)


def test_every_set_is_an_imagefolder_tree_drawn_the_same_each_time(photo_sets, tiny, tmp_path):
    for name, make in photo_sets.SOTA_SETS.items():
        make(tiny, tmp_path / "a")
        make(tiny, tmp_path / "b")
        labels = sorted(p.name for p in (tmp_path / "a" / name).iterdir())
        expected = {"cup", "pen", "box"}
        if name == "lookalike":
            expected |= {f"recoloured {n}" for n in expected}
        assert set(labels) == expected, name
        for label in labels:
            files = sorted((tmp_path / "a" / name / label).iterdir())
            assert len(files) == (15 if name == "turntable" else 4), (name, label)
            for f in files:
                assert Image.open(f).size == (64, 64)
                assert np.array_equal(pixels(f), pixels(tmp_path / "b" / name / label / f.name))  # seeded


def test_table_frames_share_one_background(photo_sets, tiny, tmp_path):
    photo_sets.table_tree(tiny, tmp_path)
    a, b = pixels(tmp_path / "table" / "cup" / "cup0.png"), pixels(tmp_path / "table" / "pen" / "pen1.png")
    assert np.mean(np.all(a == b, axis=-1)) > 0.5  # most of two frames of different labels is the same


def test_a_lookalike_is_its_labels_images_mirrored_with_hues_turned(photo_sets, tiny, tmp_path):
    photo_sets.lookalike_tree(tiny, tmp_path, pairs=3)
    original = pixels(tmp_path / "lookalike" / "cup" / "cup0.png")
    twin = pixels(tmp_path / "lookalike" / "recoloured cup" / "cup0.png")[:, ::-1]
    assert np.abs(original - twin)[30, 30].max() > 60  # the red square is another colour now
    assert np.abs(original - twin)[2, 2].max() <= 2  # the grey wall stays grey


def test_shelf_frames_show_the_neighbours_edges(photo_sets, tiny, tmp_path):
    photo_sets.shelf_tree(tiny, tmp_path)
    frame = pixels(tmp_path / "shelf" / "cup" / "cup0.png")
    edges = np.concatenate([frame[32, :4], frame[32, -4:]])
    assert np.all(np.abs(edges - 150).max(axis=-1) <= 2)  # the neighbours' wall at the sides, the cup between
    assert np.abs(frame[32, 32] - np.array([200, 40, 40])).max() <= 30
