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


@pytest.fixture(scope="module")
def stamps(tmp_path_factory):
    """A Tux Paint-like stamps folder: cut-out discs (RGBA) in two kinds, one folder skipped, one stamp opaque."""
    root = tmp_path_factory.mktemp("stamps")
    yy, xx = np.mgrid[0:80, 0:80]
    disc = ((yy - 40) ** 2 + (xx - 40) ** 2 < 30**2).astype(np.uint8) * 255
    for kind, n in (("food/fruit", 9), ("animals/birds", 8), ("symbols/letters", 9), ("food/fruit/cartoon", 9)):
        folder = root / kind
        folder.mkdir(parents=True)
        for i in range(n):
            rgba = np.zeros((80, 80, 4), np.uint8)
            rgba[..., :3] = (30 * i, 200 - 20 * i, 90)
            rgba[..., 3] = disc
            Image.fromarray(rgba, "RGBA").save(folder / f"{i}_{kind.split('/')[-1]}-{i}.png")
    Image.new("RGB", (80, 80), (9, 9, 9)).save(root / "food" / "fruit" / "photo.png")  # no alpha: not a cut-out
    return root


def test_stamp_sets_are_cut_outs_on_backgrounds_drawn_the_same_each_time(photo_sets, stamps, tmp_path):
    found = photo_sets.photo_stamps(stamps)
    assert {f.parent.relative_to(stamps).as_posix() for f in found} == {"food/fruit", "animals/birds"}
    assert photo_sets.stamp_label(Path("7_uranus.png")) == "uranus"
    assert photo_sets.stamp_label(Path("european-bear.png")) == "european bear"
    assert photo_sets.stamp_label(Path("747.png")) == "747"
    for out in ("a", "b"):
        photo_sets.stamps_objects_tree(stamps, tmp_path / out, objects=5, views=3)
        photo_sets.stamps_kinds_tree(stamps, tmp_path / out)
    objects = sorted((tmp_path / "a" / "stamps-objects").iterdir())
    assert len(objects) == 5 and all(len(list(d.iterdir())) == 3 for d in objects)
    kinds = {d.name: len(list(d.iterdir())) for d in (tmp_path / "a" / "stamps-kinds").iterdir()}
    assert kinds == {"fruit": 9, "birds": 8}
    for f in sorted((tmp_path / "a").rglob("*.png")):
        img = pixels(f)
        assert img.shape == (photo_sets.STAMP_FRAME, photo_sets.STAMP_FRAME, 3)
        assert np.array_equal(img, pixels(tmp_path / "b" / f.relative_to(tmp_path / "a")))  # seeded


def test_stamps_cutouts_are_the_objects_stamps_kept_cut_out(photo_sets, stamps, tmp_path):
    photo_sets.stamps_objects_tree(stamps, tmp_path, objects=4, views=2)
    photo_sets.stamps_cutouts_tree(stamps, tmp_path, objects=4, views=2)
    names = sorted(d.name for d in (tmp_path / "stamps-objects").iterdir())
    assert sorted(d.name for d in (tmp_path / "stamps-cutouts").iterdir()) == names  # the same stamps
    for f in sorted((tmp_path / "stamps-cutouts").rglob("*.png")):
        with Image.open(f) as img:
            assert img.mode == "RGBA"
            alpha = np.asarray(img.getchannel("A"))
        assert alpha.min() == 0 and alpha.max() == 255  # a disc cut out, cropped to it: transparent corners
        assert alpha[0].any() and alpha[:, 0].any() and alpha[-1].any() and alpha[:, -1].any()


def test_missing_stamps_are_one_line_on_how_to_get_them(photo_sets, tmp_path, capsys):
    assert photo_sets.main([str(tmp_path), "--only", "stamps-objects", "--stamps", str(tmp_path / "none")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "tuxpaint-stamps-default" in err[0] and not (tmp_path / "stamps-objects").exists()
    assert "dpkg-deb -x tuxpaint-stamps-default_*.deb" in err[0]  # the file apt-get download writes
