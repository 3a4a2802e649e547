"""A stranger's photo folder, read by every command that takes one (memory.imagefolder.scan_imagefolder):
each case works with a report of what was left out and why, or is refused in one line that says what to
do; never a traceback, never two folders merged into one label without a word."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from fastvg.cli import main
from fastvg.errors import DatasetError
from fastvg.memory.imagefolder import describe_left_out, scan_imagefolder

HIST = ["--encoder", "colour-histogram"]


def _image(path: Path, colour: tuple[int, int, int], i: int, side: int = 32) -> None:
    """A small noisy one-colour PNG (view i)."""
    rng = np.random.default_rng(hash((colour, i)) % 2**32)
    a = np.clip(np.array(colour) + rng.normal(0, 12, (side, side, 3)), 0, 255).astype(np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(a).save(path)


def _label(root: Path, name: str, n: int, colour: tuple[int, int, int]) -> Path:
    for i in range(n):
        _image(root / name / f"{i}.png", colour, i)
    return root / name


@pytest.fixture(scope="module")
def messy(tmp_path_factory) -> Path:
    """Labels with spaces and non-ASCII names, a hidden label, a folder inside a label, system files, a
    note, an iPhone photo, an empty file, a linked image, a broken link, a link loop, an empty folder and a
    label with one image."""
    root = tmp_path_factory.mktemp("messy")
    _label(root, "café au lait", 6, (150, 100, 60))
    _label(root, "杯子", 6, (20, 20, 200))
    _label(root, "red box", 6, (220, 20, 20))
    _label(root, ".hidden", 6, (20, 200, 20))
    _label(root, "one", 1, (200, 200, 20))
    shoe = _label(root, "shoe", 6, (90, 90, 90))
    _label(shoe, "more", 3, (10, 10, 10))
    for name in (".DS_Store", "Thumbs.db", "desktop.ini", "._0.png"):
        (shoe / name).write_bytes(b"\x00\x01junk")
    (shoe / "notes.txt").write_text("hello")
    (shoe / "IMG_0001.HEIC").write_bytes(b"\x00\x00\x00\x18ftypheic")
    (shoe / "empty.png").write_bytes(b"")
    os.symlink(root / "red box" / "0.png", shoe / "linked.png")
    os.symlink(shoe / "gone.png", shoe / "broken.png")
    os.symlink(shoe, shoe / "loop")
    (root / "nothing here").mkdir()
    (root / ".DS_Store").write_bytes(b"\x00")
    return root


def test_scan_reports_what_it_leaves_out(messy):
    tree = scan_imagefolder(messy)
    assert tree.labels == {
        "café au lait": "café_au_lait",
        "one": "one",
        "red box": "red_box",
        "shoe": "shoe",
        "杯子": "杯子",
    }
    assert len(tree.images["shoe"]) == 8  # six, the linked one and the empty file (refused when decoded)
    why = dict(tree.left_out)
    assert set(why) == {
        ".hidden",
        "nothing here",
        "shoe/more",
        "shoe/loop",
        "shoe/notes.txt",
        "shoe/IMG_0001.HEIC",
        "shoe/broken.png",
    }
    assert "hidden" in why[".hidden"] and "3 image(s)" in why["shoe/more"] and "HEIC" in why["shoe/IMG_0001.HEIC"]
    assert "link to nothing" in why["shoe/broken.png"] and "not an image" in why["shoe/notes.txt"]
    lines = describe_left_out([(f"x{i}", "same reason") for i in range(5)])
    assert lines == ["'x0', 'x1', 'x2' and 2 more: same reason"]


@pytest.mark.parametrize("names", [("Cup", "cup"), ("apple", "apple_"), ("cup", "cup "), ("desk lamp", "desk_lamp")])
def test_folders_that_are_one_label_are_refused_by_every_command(tmp_path, capsys, names):
    for k, name in enumerate(names):
        _label(tmp_path, name, 6, (40 * k, 100, 200))
    with pytest.raises(DatasetError, match=f"{names[0]!r} and {names[1]!r} .* both the label"):
        scan_imagefolder(tmp_path)
    for argv in (
        ["memory", "import", str(tmp_path), "--memory", str(tmp_path / ".m"), *HIST],
        ["evaluate", str(tmp_path), "--ways", "2", "--shots", "1", "--episodes", "1", *HIST],
        ["simulate", str(tmp_path), "--objects", "2", "--turns-per-object", "3", *HIST],
        ["evaluate-scenes", str(tmp_path), "--objects", "2", "--scenes", "1", *HIST],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "merge them into one folder or rename one" in err


def test_a_folder_one_level_too_high_or_low_or_a_file_is_refused_with_what_to_give(tmp_path, capsys):
    inner = tmp_path / "my photos"
    _label(inner, "apple", 3, (200, 0, 0))
    _label(inner, "pear", 3, (0, 200, 0))
    for given, says in (
        (tmp_path, f"one level too high: its folders hold folders of images. Pass {inner}."),
        (inner / "apple", "looks like one label's folder. Pass the folder above it"),
        (inner / "apple" / "0.png", "is a file, not a folder."),
        (tmp_path / "nowhere", "No such folder"),
    ):
        for argv in (
            ["evaluate", str(given), "--episodes", "1", *HIST],
            ["memory", "import", str(given), "--memory", str(tmp_path / ".m")],
        ):
            assert main(argv) == 2
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and says in err, err


def test_evaluate_says_which_labels_took_part_and_what_was_left_out(messy, tmp_path, capsys):
    argv = ["evaluate", str(messy), "--ways", "2", "--shots", "1", "--queries", "2", "--episodes", "3"]
    assert main([*argv, *HIST, "--cache", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    assert "4 of 5 labels took part; left out for too few images: 'one' (1)" in out
    assert "skipped 1 unusable image" in err and "empty.png is empty" in err
    assert "'shoe/more': a folder inside a label folder" in err and "'.hidden': a hidden folder" in err
    assert main([*argv, *HIST, "--cache", str(tmp_path), "--json", "--protocol", "thesis", "--queries", "10"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["labels"] == 5 and res["labels_left_out"] == {"one": 1} and res["unusable_images"] == 1
    assert max(res["queries_per_label"].values()) < 10 and any(w == "shoe/more" for w, _ in res["left_out"])
    assert main([*argv, *HIST, "--cache", str(tmp_path), "--protocol", "thesis", "--queries", "10"]) == 0
    assert "4 label(s) had too few images for 10 queries and gave " in capsys.readouterr().out


def test_calibration_with_a_label_smaller_than_the_shots(messy, tmp_path, capsys):
    """The open set draws among the labels that took part: a one-image label once made it fail."""
    argv = ["calibration", str(messy), "--ways", "2", "--shots", "2", "--queries", "1", "--episodes", "4"]
    assert main([*argv, "--taught", "1,3,4", *HIST, "--cache", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "open set, 3 taught label(s): AUROC" in out
    assert "open set, 4 taught label(s): not run; it needs 5 labels (4 taught, 1 never taught) and 4 took part" in out


def test_memory_import_lists_what_it_left_out_and_counts_right(messy, tmp_path, capsys):
    assert main(["memory", "import", str(messy), "--memory", str(tmp_path / "m"), *HIST]) == 0
    out, err = capsys.readouterr()
    assert (
        "Imported 26 examples (0 already there, 1 unreadable images skipped, 7 other files or folders left out)" in out
    )
    assert f"fastvg: left out of {messy}: 'shoe/IMG_0001.HEIC': a HEIC photo" in err
    assert main(["memory", "list", "--json", "--memory", str(tmp_path / "m")]) == 0
    labels = json.loads(capsys.readouterr().out)["labels"]
    assert labels == {"café_au_lait": 6, "one": 1, "red_box": 6, "shoe": 7, "杯子": 6}


def test_simulate_on_a_home_relative_path_and_a_refusal_that_names_what_fits(messy, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("HOME", str(messy.parent))
    argv = ["simulate", f"~/{messy.name}", "--objects", "3", "--turns-per-object", "5", *HIST, "--json"]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["objects"] == 3 and "'shoe/more'" in err
    assert main(["simulate", str(messy), "--objects", "5", "--turns-per-object", "6", *HIST]) == 2
    assert "use --objects 4 or --turns-per-object 1 (or fewer)" in capsys.readouterr().err


def test_the_dir_camera_on_a_tree_or_a_file_says_what_to_give(messy):
    from fastvg.errors import CameraError
    from fastvg.vision.frames import ImageFolderCamera

    with pytest.raises(CameraError, match="holds folders of images, not images: .*dir:.*café au lait"):
        ImageFolderCamera(messy)
    with pytest.raises(CameraError, match="is a file, not a folder: show one image with --camera image:"):
        ImageFolderCamera(messy / "one" / "0.png")


def test_a_damaged_exif_block_decodes_without_a_warning_on_stderr(tmp_path):
    """Edited photos carry EXIF that Pillow finds corrupt: the image is read upright-as-stored, quietly."""
    buf = tmp_path / "edited.jpg"
    Image.new("RGB", (64, 48), (10, 120, 200)).save(buf, quality=80)
    data = buf.read_bytes()
    seg = b"Exif\x00\x00MM\x00*\x00\x00\x00\x08\x00\x05" + b"\x01\x12\x00\x03" + b"\x00" * 6  # IFD cut short
    buf.write_bytes(data[:2] + b"\xff\xe1" + (len(seg) + 2).to_bytes(2, "big") + seg + data[2:])
    code = f"from fastvg.vision.preprocess import load_image; print(load_image({str(buf)!r}).shape)"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    run = subprocess.run(
        [sys.executable, "-W", "default", "-c", code], capture_output=True, text=True, env=env, timeout=60
    )
    assert run.returncode == 0 and run.stdout.strip() == "(48, 64, 3)" and run.stderr == "", run.stderr


def test_experiment_5_on_another_tree_leaves_out_labels_too_small_and_says_so(messy, tmp_path, capsys):
    """Experiment 5 draws 5 support images of every label: a one-image label once made it fail."""
    argv = [
        "experiment",
        "5",
        "--quick",
        "--sota",
        str(messy),
        "--out",
        str(tmp_path),
        "--encoders",
        "colour-histogram",
    ]
    assert main([*argv, "--repeats", "0"]) == 0
    out = capsys.readouterr().out
    assert "Left out, fewer than 6 usable images: one (1)" in out and "'shoe/more': a folder inside" in out
