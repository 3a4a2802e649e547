"""Zip and folder imports stream: members decoded one at a time, shrunk at once, pixels bounded in all.

Issue 14, items 3 and 6: a 13 KB zip of ten 7000 x 7000 members peaked at
2.1 GB (every decoded frame was held until the import began); a manifest.json
nested 100,000 deep ended in RecursionError (a 500). Generated images only.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import robustness

from fastvg.interfaces.web import archive
from fastvg.interfaces.web.archive import ArchiveError, read_imagefolder_zip
from fastvg.memory.store import MAX_STORED_SIDE, Memory

SRC = Path(__file__).resolve().parents[1] / "src"


def _png(colour: tuple[int, int, int], size: tuple[int, int] = (64, 48)) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", size, colour).save(buf, format="PNG")
    return buf.getvalue()


def _zip(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


_IMPORT_PEAK = r"""
import resource, sys
from fastvg.interfaces.web.archive import read_imagefolder_zip
from fastvg.memory.store import Memory
data = open(sys.argv[1], "rb").read()
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
contents = read_imagefolder_zip(data)
with Memory.open(sys.argv[2]) as mem:
    added, skipped = mem.import_frames(((l, f, m) for l, f, m in contents.images), total=len(contents.images))
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print((after - before) // 1024, added, skipped, len(contents.refused))
"""


def _import_peak(tmp_path: Path, data: bytes) -> tuple[int, int, int, int]:
    """(MB the import added to a fresh process's peak resident memory, added, skipped, refused)."""
    (tmp_path / "a.zip").write_bytes(data)
    env = {**os.environ, "PYTHONPATH": str(SRC), "FASTVG_PROGRESS": "0"}
    out = subprocess.run(
        [sys.executable, "-c", _IMPORT_PEAK, str(tmp_path / "a.zip"), str(tmp_path / "m")],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        check=True,
    ).stdout.split()
    mb, added, skipped, refused = map(int, out)
    return mb, added, skipped, refused


def test_a_small_zip_of_pixel_bombs_costs_little(tmp_path):
    bomb = robustness._png(7000, 7000, colour=2)
    data = _zip({f"bomb/{i}.png": bomb for i in range(10)} | {"apple/a.png": _png((200, 0, 0))})
    assert len(data) < 100_000
    mb, added, skipped, refused = _import_peak(tmp_path, data)
    assert (added, skipped, refused) == (1, 0, 10)
    assert mb < 60, f"importing ten 7000 x 7000 members cost {mb} MB"  # was 2.1 GB


def test_large_jpeg_members_are_decoded_small_and_one_at_a_time(tmp_path):
    buf = io.BytesIO()
    Image.new("RGB", (7000, 7000), (10, 120, 200)).save(buf, format="JPEG", quality=20)
    members = {}
    for i in range(10):  # ten different images, so none is skipped as a duplicate
        img = Image.new("RGB", (4000, 3000), (i * 20, 100, 50))
        b = io.BytesIO()
        img.save(b, format="JPEG", quality=20)
        members[f"big/{i}.jpg"] = b.getvalue()
    members["big/huge.jpg"] = buf.getvalue()
    mb, added, skipped, refused = _import_peak(tmp_path, _zip(members))
    assert (added, skipped, refused) == (11, 0, 0)
    assert mb < 150, f"importing eleven large JPEGs cost {mb} MB"
    with Memory.open(tmp_path / "m", readonly=True) as mem:
        assert max(max(e.width, e.height) for e in mem.examples()) == MAX_STORED_SIDE


def test_members_are_decoded_only_as_the_import_takes_them(monkeypatch):
    calls = []
    real = archive.decode_image
    monkeypatch.setattr(archive, "decode_image", lambda data, **kw: calls.append(kw) or real(data, **kw))
    contents = read_imagefolder_zip(_zip({f"red/{i}.png": _png((200, i, 0)) for i in range(5)}))
    assert len(contents.images) == 5 and calls == []
    it = iter(contents.images)
    label, frame, member = next(it)
    assert (label, member, frame.shape) == ("red", "red/0.png", (48, 64, 3)) and len(calls) == 1
    assert calls[0]["max_side"] == MAX_STORED_SIDE
    assert len(list(it)) == 4


def test_an_archive_of_too_many_pixels_in_all_is_refused_before_decoding(monkeypatch):
    monkeypatch.setattr(archive, "MAX_ARCHIVE_PIXELS", 3 * 64 * 48)
    monkeypatch.setattr(archive, "decode_image", lambda *a, **k: pytest.fail("decoded"))
    with pytest.raises(ArchiveError, match="gigapixels in all; split it"):
        read_imagefolder_zip(_zip({f"red/{i}.png": _png((200, i, 0)) for i in range(4)}))
    assert len(read_imagefolder_zip(_zip({f"red/{i}.png": _png((200, i, 0)) for i in range(3)})).images) == 3


def test_a_deeply_nested_manifest_is_a_clear_error():
    deep = b"[" * 100_000 + b"]" * 100_000
    with pytest.raises(ArchiveError, match="not a fastvg manifest.*nested too deeply"):
        read_imagefolder_zip(_zip({"manifest.json": deep, "red/a.png": _png((200, 0, 0))}))
    nested = json.dumps({"examples": []}).encode()[:-1] + b', "x": ' + b'{"a":' * 50_000 + b"1" + b"}" * 50_000 + b"}"
    with pytest.raises(ArchiveError, match="nested too deeply"):
        read_imagefolder_zip(_zip({"manifest.json": nested, "red/a.png": _png((200, 0, 0))}))


def test_undecodable_members_are_listed_not_fatal(tmp_path):
    contents = read_imagefolder_zip(_zip({"red/a.png": _png((200, 0, 0)), "red/b.png": b"\x89PNG broken"}))
    with Memory.open(tmp_path / "m") as mem:
        added, _ = mem.import_frames(contents.images, total=len(contents.images))
    assert added == 1 and len(contents.refused) == 1 and "red/b.png" in contents.refused[0]


def test_import_frames_holds_one_frame_as_given_at_a_time(tmp_path):
    """40 frames of 3000 x 1000 (9 MB each): held a batch of 32 at once before (288 MB); now one at a time."""

    def frames():
        for i in range(40):
            frame = np.full((1000, 3000, 3), i, dtype=np.uint8)
            frame[0, 0] = (i, 255 - i, 7)
            yield "grey", frame, f"gen:{i}"

    with Memory.open(tmp_path / "m") as mem:
        tracemalloc.start()
        try:
            added, skipped = mem.import_frames(frames(), total=40)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert (added, skipped) == (40, 0)
        assert all(e.width == MAX_STORED_SIDE for e in mem.examples())
    assert peak < 100 * 2**20, f"import_frames peaked at {peak / 2**20:.0f} MB of Python allocations"


def test_folder_import_decodes_large_jpegs_at_reduced_scale(tmp_path):
    (tmp_path / "tree" / "blue").mkdir(parents=True)
    Image.new("RGB", (6000, 4000), (0, 0, 200)).save(tmp_path / "tree" / "blue" / "b.jpg", quality=30)
    with Memory.open(tmp_path / "m") as mem:
        rep = mem.import_folder(tmp_path / "tree")
        assert rep.added == 1 and (mem.examples()[0].width, mem.examples()[0].height) == (1024, 683)


def test_two_zip_folders_that_are_one_label_are_refused_not_merged():
    """As a folder import refuses them (fastvg.memory.imagefolder): "Cup" and "cup" would be stored as one label."""
    data = _zip({"Cup/0.png": _png((200, 0, 0)), "cup/1.png": _png((0, 200, 0)), "red/2.png": _png((9, 9, 9))})
    with pytest.raises(ArchiveError, match=r"'Cup' and 'cup' of the zip are both the label 'cup'"):
        read_imagefolder_zip(data)
