"""The memory store: atomic writes, every operation, ImageFolder round trips, self-check, one writer."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import generated_path, sota_path
from fastvg.errors import DatasetError, FastvgError, InvalidImageError, InvalidLabelError, MemoryInUseError
from fastvg.memory.store import Memory
from fastvg.vision.preprocess import image_hash, load_image


@pytest.fixture()
def frames():
    """Generated pictures: the store's behaviour does not depend on what they show (runs without data)."""
    return {lbl: [load_image(generated_path(lbl, i)) for i in range(3)] for lbl in ("apple", "desk_lamp")}


def test_add_list_and_reopen(tmp_path, frames):
    with Memory.open(tmp_path / "m") as mem:
        ex = mem.add(frames["apple"][0], "Apple", source="test", features={"enc": np.ones(4, np.float32)})
        mem.add(frames["desk_lamp"][0], "desk lamp")
        assert ex.label == "apple" and ex.width == 224 and ex.source == "test"
        assert mem.labels() == {"apple": 1, "desk_lamp": 1}
    with Memory.open(tmp_path / "m") as mem:
        assert mem.labels() == {"apple": 1, "desk_lamp": 1}
        (stored,) = mem.examples("apple")
        assert image_hash(mem.load_image(stored)) == image_hash(frames["apple"][0])  # lossless
        assert mem.features.get_many("enc", [stored.image_sha256])[stored.image_sha256].tolist() == [1, 1, 1, 1]
        assert mem.check().ok


def test_remove_forget_rename(tmp_path, frames):
    with Memory.open(tmp_path / "m") as mem:
        ids = [mem.add(f, "apple").id for f in frames["apple"]]
        for f in frames["desk_lamp"]:
            mem.add(f, "desk_lamp")
        removed = mem.remove(ids[1])
        assert not mem.image_path(removed).exists()
        assert mem.count("apple") == 2
        assert mem.rename("desk lamp", "lamp") == 3
        assert mem.labels() == {"apple": 2, "lamp": 3}
        assert mem.rename("lamp", "apple") == 3  # merge
        assert mem.labels() == {"apple": 5}
        assert mem.forget("apple") == 5
        assert mem.labels() == {} and mem.check().ok
        assert list((tmp_path / "m" / "images").glob("*.png")) == []
        with pytest.raises(FastvgError, match="no label"):
            mem.rename("pear", "apple")
        with pytest.raises(FastvgError, match="no example"):
            mem.remove(999)


def test_bad_input_leaves_store_intact(tmp_path, frames):
    with Memory.open(tmp_path / "m") as mem:
        mem.add(frames["apple"][0], "apple")
        with pytest.raises(InvalidLabelError):
            mem.add(frames["apple"][1], "../x")
        with pytest.raises(InvalidLabelError):
            mem.add(frames["apple"][1], "x" * 10_000)
        with pytest.raises(InvalidImageError):
            mem.add(np.zeros((0, 0, 3), np.uint8), "apple")
        with pytest.raises(InvalidImageError):
            mem.add(np.zeros((5, 5, 3), np.float32), "apple")
        assert mem.labels() == {"apple": 1}
        assert mem.check().ok


def test_second_writer_is_refused_with_a_clear_message(tmp_path):
    Memory.open(tmp_path / "m").close()
    with Memory.open(tmp_path / "m"):
        code = (
            "import sys\nfrom fastvg.memory.store import Memory\nfrom fastvg.errors import MemoryInUseError\n"
            f"try:\n    Memory.open({str(tmp_path / 'm')!r})\nexcept MemoryInUseError as e:\n"
            "    print(e); sys.exit(3)\n"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert out.returncode == 3 and "in use by process" in out.stdout
        with Memory.open(tmp_path / "m", readonly=True) as ro:  # readers are fine
            assert ro.labels() == {}
    with Memory.open(tmp_path / "m"):  # released on close
        pass


def test_unfinished_write_is_recovered(tmp_path, frames):
    with Memory.open(tmp_path / "m") as mem:
        mem.add(frames["apple"][0], "apple")
    # what a crash between rename and commit, or during the temp write, leaves behind
    (tmp_path / "m" / "images" / "deadbeef.png").write_bytes(b"half")
    (tmp_path / "m" / "images" / ".tmp" / "cafe.png").write_bytes(b"half")
    with Memory.open(tmp_path / "m", readonly=True) as ro:
        rep = ro.check()
        assert rep.ok and rep.in_flight  # read-only: reported, not judged
    with Memory.open(tmp_path / "m") as mem:
        assert len(mem.recovered) == 2
        rep = mem.check()
        assert rep.ok and rep.examples == 1


def test_check_finds_damage(tmp_path, frames):
    with Memory.open(tmp_path / "m") as mem:
        a = mem.add(frames["apple"][0], "apple", features={"enc": np.ones(3, np.float32)})
        b = mem.add(frames["apple"][1], "apple", features={"enc": np.ones(3, np.float32)})
        mem.image_path(a).unlink()
        mem.image_path(b).write_bytes(mem.image_path(b).read_bytes()[:100])
        c = mem.add(frames["apple"][2], "apple")  # no features for "enc"
        rep = mem.check()
        assert not rep.ok
        text = "\n".join(rep.problems)
        assert "missing" in text and "not a readable image" in text
        assert rep.notes == ["1 examples have no enc features yet"]
        assert c.id > b.id


def test_imagefolder_import_export_roundtrip(tmp_path, sota, plumbing_encoder):
    encoder = plumbing_encoder
    with Memory.open(tmp_path / "m") as mem:
        rep = mem.import_folder(sota, per_label=2, encoder=encoder)
        assert rep.added == 40 and len(rep.labels) == 20 and set(rep.labels.values()) == {2}
        again = mem.import_folder(sota, per_label=2, encoder=encoder)
        assert again.added == 0 and again.skipped_duplicates == 40
        assert mem.check(encoder=encoder).ok  # deep check: stored features match the images
        assert mem.export_folder(tmp_path / "out") == 40
        with pytest.raises(FastvgError, match="empty folder"):
            mem.export_folder(tmp_path / "out")
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert len(manifest["examples"]) == 40
    assert sorted(p.name for p in (tmp_path / "out").iterdir() if p.is_dir())[:2] == ["apple", "banana"]
    with Memory.open(tmp_path / "m2") as mem2:
        assert mem2.import_folder(tmp_path / "out").added == 40
        assert mem2.labels() == Memory.open(tmp_path / "m", readonly=True).labels()


def test_import_skips_folders_whose_name_cannot_be_a_label(tmp_path):
    """One badly named folder does not stop the import of the others; it is reported. None usable: an error."""
    import shutil

    tree = tmp_path / "tree"
    for name, src in (("apple", "apple"), ("___", "pen"), ("x" * 200, "cup")):
        (tree / name).mkdir(parents=True)
        shutil.copy(generated_path(src, 0), tree / name / "0.png")
    with Memory.open(tmp_path / "m") as mem:
        rep = mem.import_folder(tree)
        assert rep.added == 1 and rep.labels == {"apple": 1}
        assert not rep.refused and len(rep.left_out) == 2
        assert all("cannot be a label" in why for _, why in rep.left_out)
        shutil.rmtree(tree / "apple")
        with pytest.raises(DatasetError, match="has no label folders with images .*cannot be a label"):
            mem.import_folder(tree)
        assert len(mem) == 1


def test_read_only_check_racing_a_forget_is_not_damage(tmp_path, frames):
    """A label forgotten by the writer while a read-only check runs: its images vanish after the check's
    snapshot was read. That is reported as in flight, not as damage; a truly missing image still is."""
    with Memory.open(tmp_path / "m") as writer:
        for i in range(3):
            writer.add(frames["apple"][i], "apple")
        pen = writer.add(frames["desk_lamp"][0], "desk lamp")
        (tmp_path / "m" / pen.image).unlink()  # real damage: a row whose image is gone
        with Memory.open(tmp_path / "m", readonly=True) as ro:
            real_path = ro.image_path
            forgotten = []

            def path_then_forget(example):  # the writer acts right after the check read its rows
                if not forgotten:
                    forgotten.append(writer.forget("apple"))
                return real_path(example)

            ro.image_path = path_then_forget  # type: ignore[method-assign]
            rep = ro.check()
        assert forgotten == [3]
        assert rep.examples == 4  # the snapshot the check read
        assert len(rep.problems) == 1 and "desk_lamp" in rep.problems[0] and "missing" in rep.problems[0]
        assert sum("removed while checking" in m for m in rep.in_flight) == 3


def test_a_read_only_open_waits_for_a_store_being_created(tmp_path, monkeypatch):
    """A writer makes memory.sqlite3, then turns on WAL and writes the schema: a read-only open in between
    (`memory list` beside a starting chat) waits for it, and says so in a line when it never comes."""
    import threading

    import fastvg.memory.store as store

    monkeypatch.setattr(store, "READABLE_WAIT_S", 0.3)
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "memory.sqlite3").touch()  # the file as the writer has just made it
    with pytest.raises(FastvgError, match="cannot be read yet"):
        Memory.open(empty, readonly=True)

    monkeypatch.setattr(store, "READABLE_WAIT_S", 10.0)
    later = tmp_path / "later"
    later.mkdir()
    (later / "memory.sqlite3").touch()

    def create() -> None:
        time.sleep(0.2)
        Memory.open(later).close()  # WAL and the schema written into the file the reader has open

    t = threading.Thread(target=create)
    t.start()
    try:
        with Memory.open(later, readonly=True) as mem:
            assert mem.labels() == {}
    finally:
        t.join()
