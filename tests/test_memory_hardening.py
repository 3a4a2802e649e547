"""The memory on disk is private, refuses folders that are not memories, and prints nothing that drives a terminal.

Issue 14, items 5, 8 and 13: zip member names went verbatim into an example's
source and `memory list --examples` printed them raw (a crafted archive set the
window title and cleared the screen); the memory's files were world-readable;
`memory list` on a file said "The memory is empty." (exit 0); `--memory` on an
unrelated folder quietly made it a memory; labels with spaces were listed as
`red_thing`. Generated images only.
"""

from __future__ import annotations

import io
import json
import os
import sqlite3
import stat
import zipfile

import numpy as np
import pytest
from PIL import Image

from fastvg.cli import main
from fastvg.errors import FastvgError
from fastvg.interfaces.web.archive import read_imagefolder_zip
from fastvg.memory.labels import clean_text, printable
from fastvg.memory.store import Memory, memory_dir_state

EVIL = "evil\x1b]0;pwned\x07\x1b[2J\x1b[31mmemory check FAILED\u202e\u200b.png"


def _frame(value: int) -> np.ndarray:
    frame = np.full((40, 50, 3), value, dtype=np.uint8)
    frame[0, 0] = (value, 1, 2)
    return frame


def _png(value: int) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(_frame(value)).save(buf, format="PNG")
    return buf.getvalue()


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def _no_escapes(text: str) -> None:
    assert "\x1b" not in text and "\x07" not in text and "\u202e" not in text and "\u200b" not in text


# ------------------------------------------------------------------ escape sequences


def test_sources_are_cleaned_when_stored(tmp_path):
    with Memory.open(tmp_path / "m") as mem:
        ex = mem.add(_frame(1), "red", source=f"import:{EVIL}\nsecond line")
        [ex2] = mem.add_many([(_frame(2), "red", EVIL)])
        for e in (ex, ex2, *mem.examples()):
            _no_escapes(e.source)
            assert "\n" not in e.source and "memory check FAILED" in e.source


def test_zip_member_names_reach_the_store_clean(tmp_path):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr(f"red/{EVIL}", _png(3))
    contents = read_imagefolder_zip(buf.getvalue())
    with Memory.open(tmp_path / "m") as mem:
        mem.import_frames(((lbl, f, f"web-import:{m}") for lbl, f, m in contents.images))
        [ex] = mem.examples()
    _no_escapes(ex.source)


def test_memory_list_escapes_what_an_older_store_holds(tmp_path, capsys):
    with Memory.open(tmp_path / "m") as mem:
        mem.add(_frame(4), "red thing", source="camera")
    con = sqlite3.connect(tmp_path / "m" / "memory.sqlite3")  # written raw, as before sources were cleaned
    con.execute("UPDATE examples SET source=?", (EVIL,))
    con.commit()
    con.close()
    assert main(["memory", "list", "--examples", "--memory", str(tmp_path / "m")]) == 0
    out = capsys.readouterr().out
    _no_escapes(out)
    assert "\\x1b]0;pwned\\x07" in out and "\\u202e" in out and "red thing" in out


def test_printable_and_clean_text_leave_ordinary_text_alone():
    for text in ("apple", "desk lamp", "تفاحة", "苹果", "👩‍🔬"[:1], "café", "import:/home/x/a b.png"):
        assert printable(text) == text and clean_text(text) == text
    assert printable("a\x00b") == "a\\x00b" and clean_text("a\tb\x00c") == "a bc"
    assert len(clean_text("x" * 1000)) == 500


def test_error_messages_are_escaped(tmp_path, capsys):
    folder = tmp_path / f"tree{EVIL}"
    assert main(["memory", "import", str(folder), "--memory", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    _no_escapes(err)
    assert err.startswith("fastvg: error: No such folder")


# ------------------------------------------------------------------ privacy


def test_a_new_memory_is_private(tmp_path):
    with Memory.open(tmp_path / "m") as mem:
        mem.add(_frame(5), "red")
        mem.add_many([(_frame(6), "red", "x")])
        d = mem.directory
        for folder in (d, d / "images", d / "images" / ".tmp"):
            assert _mode(folder) == 0o700, folder
        files = [d / "memory.sqlite3", d / "lock", *(d / "images").glob("*.png")]
        files += [p for p in (d / "memory.sqlite3-wal", d / "memory.sqlite3-shm") if p.exists()]
        assert len(files) >= 4
        for f in files:
            assert _mode(f) == 0o600, f


def test_feature_snapshots_are_private(tmp_path):
    from fastvg.memory.store import _FeatureSnapshot

    snap = _FeatureSnapshot(tmp_path / "features", "enc", 4)
    snap.write(np.zeros((3, 4), dtype=np.float32), [(1, "a", "h1"), (2, "a", "h2"), (3, "a", "h3")], 0)
    assert _mode(tmp_path / "features") == 0o700
    assert {_mode(p) for p in (tmp_path / "features").iterdir()} == {0o600}


def test_an_older_world_readable_memory_is_tightened_on_open(tmp_path):
    with Memory.open(tmp_path / "m") as mem:
        mem.add(_frame(7), "red")
    d = tmp_path / "m"
    for p in (d, d / "images", d / "images" / ".tmp"):
        os.chmod(p, 0o755)
    for p in (d / "memory.sqlite3", d / "lock"):
        os.chmod(p, 0o644)
    with Memory.open(d, readonly=True):
        assert _mode(d) == 0o755  # a read-only open changes nothing
    with Memory.open(d):
        assert _mode(d) == _mode(d / "images") == _mode(d / "images" / ".tmp") == 0o700
        assert _mode(d / "memory.sqlite3") == _mode(d / "lock") == 0o600


# ------------------------------------------------------------------ what --memory points at


def test_an_unrelated_folder_is_not_turned_into_a_memory(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "holiday.jpg").write_bytes(b"x")
    with pytest.raises(FastvgError, match="not a fastvg memory.*holiday.jpg.*new or empty folder"):
        Memory.open(folder)
    assert sorted(p.name for p in folder.iterdir()) == ["holiday.jpg"]  # nothing created there
    with pytest.raises(FastvgError, match="not a fastvg memory"):
        Memory.open(folder, readonly=True)
    assert memory_dir_state(folder) == "other"
    (tmp_path / "empty").mkdir()
    Memory.open(tmp_path / "empty").close()  # an empty folder becomes a memory
    assert memory_dir_state(tmp_path / "empty") == "memory"
    (tmp_path / "empty" / "notes.txt").write_text("mine")  # a memory with a file of the user's stays one
    Memory.open(tmp_path / "empty").close()
    assert memory_dir_state(tmp_path / "nothing") == "missing"


def test_memory_list_on_a_file_is_an_error(tmp_path, capsys):
    f = tmp_path / "file.txt"
    f.write_text("not a memory")
    assert main(["memory", "list", "--memory", str(f)]) == 2
    err = capsys.readouterr().err
    assert "is a file, not a memory directory" in err
    assert main(["memory", "list", "--json", "--memory", str(f)]) == 2
    capsys.readouterr()
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "a.jpg").write_bytes(b"x")
    assert main(["memory", "list", "--memory", str(folder)]) == 2
    assert "not a fastvg memory" in capsys.readouterr().err
    for empty in (tmp_path / "missing", tmp_path / "empty"):
        if empty.name == "empty":
            empty.mkdir()
        assert main(["memory", "list", "--memory", str(empty)]) == 0
        assert capsys.readouterr().out.strip() == "The memory is empty."
        assert main(["memory", "list", "--json", "--memory", str(empty)]) == 0
        assert json.loads(capsys.readouterr().out) == {"labels": {}}


def test_memory_list_shows_labels_as_they_are_said(tmp_path, capsys):
    with Memory.open(tmp_path / "m") as mem:
        mem.add(_frame(8), "Red  Thing")
        mem.add(_frame(9), "apple")
    assert main(["memory", "list", "--memory", str(tmp_path / "m")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split("  ")[0].strip() for ln in lines] == ["apple", "red thing"]
    assert main(["memory", "list", "--json", "--memory", str(tmp_path / "m")]) == 0
    assert json.loads(capsys.readouterr().out) == {"labels": {"apple": 1, "red_thing": 1}}  # stored form
    assert main(["memory", "forget", "red thing", "--memory", str(tmp_path / "m")]) == 0
    assert capsys.readouterr().out.strip() == "Forgot red thing (1 examples)."
