"""What decoding an image may cost: pixel bombs, reduced JPEG decoding, concurrent decodes, files that are not.

Issue 14, items 2 and 4: a 143 KB PNG that decodes to 49 megapixels cost about
550 MB, a 16-bit 7000 x 7000 PNG 1.4 GB; `/show /dev/zero` read until the
kernel killed the chat; a 2 GiB sparse .png was read whole before the 64 MiB
refusal. Peaks are measured in a fresh Python process (its ru_maxrss), so they
are the decode's own. Generated images only: no data set needed.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import robustness

from fastvg.errors import InvalidImageError
from fastvg.vision import preprocess
from fastvg.vision.preprocess import (
    MAX_FILE_BYTES,
    MAX_PIXELS,
    decode_image,
    fit_within,
    image_size,
    load_image,
    read_file,
    to_rgb_array,
)

SRC = Path(__file__).resolve().parents[1] / "src"

_PEAK = r"""
import resource, sys
from fastvg.errors import InvalidImageError
from fastvg.vision.preprocess import load_image
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
try:
    shape = load_image(sys.argv[1], max_side=int(sys.argv[2]) or None).shape  # 0: full size
    outcome = "x".join(map(str, shape))
except InvalidImageError as exc:
    outcome = "refused: " + str(exc)
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print((after - before) // 1024)
print(outcome)
"""


def _decode_peak(path: Path, max_side: int = 0) -> tuple[int, str]:
    """(MB the decode added to a fresh process's peak resident memory, shape or refusal)."""
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    out = subprocess.run(
        [sys.executable, "-c", _PEAK, str(path), str(max_side)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=True,
    ).stdout.splitlines()
    return int(out[0]), out[1]


@pytest.fixture(scope="module")
def bombs(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("bombs")
    paths = {}
    for name, data in robustness.pixel_bombs().items():
        (folder / name).write_bytes(data)
        paths[name] = folder / name
    return paths


def test_the_bombs_are_small_files_of_many_pixels(bombs):
    for name, path in bombs.items():
        w, h = image_size(path.read_bytes())
        assert path.stat().st_size < 1_000_000 and w * h >= 36_000_000 > MAX_PIXELS, name


@pytest.mark.parametrize("name", ["bomb-rgb-7000.png", "bomb-grey16-7000.png", "bomb-rgba-7000.png"])
def test_png_bombs_are_refused_from_the_header(bombs, name):
    mb, outcome = _decode_peak(bombs[name])
    assert outcome.startswith("refused: ") and "7000 x 7000" in outcome and "Resize it" in outcome
    assert mb < 30, f"refusing {name} cost {mb} MB"


def test_a_huge_jpeg_is_decoded_at_reduced_scale(bombs):
    mb, outcome = _decode_peak(bombs["bomb-7000.jpg"])
    assert outcome == "3500x3500x3"  # full size asked: libjpeg's 1/2 scale, 12 megapixels, within the limit
    assert mb < 150, f"decoding a 7000 x 7000 JPEG cost {mb} MB"
    mb, outcome = _decode_peak(bombs["bomb-7000.jpg"], max_side=1024)
    assert outcome == "1024x1024x3" and mb < 40  # decoded at 1/4 scale (1750 x 1750), then shrunk
    assert decode_image(bombs["bomb-7000.jpg"].read_bytes()).shape == (2048, 2048, 3)  # the default frame size


def test_a_progressive_jpeg_too_large_to_decode_whole_is_refused(bombs):
    mb, outcome = _decode_peak(bombs["bomb-progressive-6000.jpg"])
    assert outcome.startswith("refused: ") and "progressive" in outcome and mb < 30
    small = io.BytesIO()
    Image.new("RGB", (800, 600), (1, 2, 3)).save(small, format="JPEG", progressive=True)
    assert decode_image(small.getvalue()).shape == (600, 800, 3)


def test_an_image_at_the_limit_costs_about_seven_bytes_a_pixel(tmp_path):
    side = int(MAX_PIXELS**0.5)
    for colour, depth in ((6, 8), (0, 16)):  # RGBA composited on white; 16-bit grey scaled to 8 bits
        path = tmp_path / f"limit-{colour}-{depth}.png"
        path.write_bytes(robustness._png(side, side, colour=colour, depth=depth))
        mb, outcome = _decode_peak(path)
        assert outcome == f"{side}x{side}x3"
        assert _decode_peak(path, max_side=preprocess.MAX_FRAME_SIDE)[0] < 8 * MAX_PIXELS / 2**20
        assert mb < 8 * MAX_PIXELS / 2**20, f"colour {colour}, {depth} bits: {mb} MB"  # was ~26 B/px (RGBA)


@pytest.mark.parametrize("mode", ["RGBA", "LA", "P-transparent", "I;16", "L", "CMYK", "P", "F"])
def test_converting_in_strips_gives_what_converting_whole_gives(mode, monkeypatch):
    rng = np.random.default_rng(0)
    w, h = 700, 300
    rgba = Image.fromarray(rng.integers(0, 256, (h, w, 4), dtype=np.uint8), "RGBA")
    if mode == "P-transparent":
        img = rgba.convert("RGB").convert("P", palette=Image.Palette.ADAPTIVE)
        img.info["transparency"] = 3
    elif mode == "I;16":
        img = Image.fromarray(rng.integers(0, 65536, (h, w), dtype=np.uint16))
    elif mode == "F":
        img = Image.fromarray(rng.normal(size=(h, w)).astype(np.float32))
    else:
        img = rgba.convert(mode)
    whole = to_rgb_array(img)
    monkeypatch.setattr(preprocess, "_STRIP_PIXELS", w * 7)  # strips of 7 rows, the last one short
    np.testing.assert_array_equal(to_rgb_array(img), whole)


def test_fit_within_keeps_the_aspect_and_leaves_small_frames_alone():
    frame = np.zeros((3000, 1500, 3), dtype=np.uint8)
    assert fit_within(frame, 1024).shape == (1024, 512, 3)
    small = np.zeros((100, 50, 3), dtype=np.uint8)
    assert fit_within(small, 1024) is small


def test_at_most_a_few_decodes_run_at_once(monkeypatch):
    png = io.BytesIO()
    Image.new("RGB", (64, 64), (9, 9, 9)).save(png, format="PNG")
    data = png.getvalue()
    running, peak, lock = [0], [0], threading.Lock()
    real = preprocess.to_rgb_array

    def slow(img, name="image"):
        with lock:
            running[0] += 1
            peak[0] = max(peak[0], running[0])
        time.sleep(0.05)
        with lock:
            running[0] -= 1
        return real(img, name)

    monkeypatch.setattr(preprocess, "to_rgb_array", slow)
    threads = [threading.Thread(target=decode_image, args=(data,)) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert peak[0] == preprocess.MAX_CONCURRENT_DECODES


def test_decodes_run_on_the_decoder_threads_and_survive_a_fork():
    png = io.BytesIO()
    Image.new("RGB", (64, 64), (9, 9, 9)).save(png, format="PNG")
    names = []
    real = preprocess._decode
    preprocess._decode = lambda *a: names.append(threading.current_thread().name) or real(*a)
    try:
        decode_image(png.getvalue())
    finally:
        preprocess._decode = real
    assert names and names[0].startswith("fastvg-decode")
    pid = os.fork()
    if pid == 0:  # the parent's decoder threads do not exist here: the child must start its own
        try:
            os._exit(0 if decode_image(png.getvalue()).shape == (64, 64, 3) else 1)
        except BaseException:
            os._exit(2)
    deadline = time.monotonic() + 60
    while (done := os.waitpid(pid, os.WNOHANG))[0] == 0:
        if time.monotonic() > deadline:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
            pytest.fail("a decode in a forked child waited for the parent's decoder threads")
        time.sleep(0.01)
    assert os.waitstatus_to_exitcode(done[1]) == 0


def test_only_image_decoders_are_used():
    eps = b"%!PS-Adobe-3.0 EPSF-3.0\n%%BoundingBox: 0 0 64 64\nshowpage\n"
    with pytest.raises(InvalidImageError, match="not a readable image"):
        decode_image(eps, name="page.eps")


# ------------------------------------------------------------------ files that are not image files


def test_dev_zero_is_refused_without_reading():
    t0 = time.perf_counter()
    with pytest.raises(InvalidImageError, match="not a regular file"):
        load_image("/dev/zero")
    assert time.perf_counter() - t0 < 1


def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "frame.png"
    os.mkfifo(fifo)
    with pytest.raises(InvalidImageError, match="not a regular file"):
        load_image(fifo)


def test_a_huge_sparse_file_is_refused_from_its_size(tmp_path):
    sparse = tmp_path / "huge.png"
    with open(sparse, "wb") as f:
        f.truncate(2 * 2**30)
    mb, outcome = _decode_peak(sparse)
    assert outcome.startswith("refused: ") and "larger than the limit of 64 MiB" in outcome
    assert mb < 30, f"refusing a 2 GiB sparse file cost {mb} MB"


def test_reading_stops_one_byte_past_the_limit(tmp_path, monkeypatch):
    path = tmp_path / "a.png"
    path.write_bytes(b"x" * 101)
    assert read_file(path, limit=101) == b"x" * 101
    with pytest.raises(InvalidImageError, match="larger than the limit"):
        read_file(path, limit=100)
    reads = []
    real = os.read
    monkeypatch.setattr(os, "fstat", lambda fd, real_fstat=os.fstat: _claims_small(real_fstat(fd)))
    monkeypatch.setattr(os, "read", lambda fd, n: reads.append(n) or real(fd, n))
    with pytest.raises(InvalidImageError, match="larger than the limit"):  # a file that grew after fstat
        read_file(path, limit=10)
    assert sum(reads) <= 11 + 1
    assert MAX_FILE_BYTES == 64 * 2**20


def _claims_small(st: os.stat_result) -> os.stat_result:
    fields = list(st)
    fields[6] = 1  # st_size
    return os.stat_result(fields)


def test_missing_files_folders_and_bad_names_are_refused_clearly(tmp_path):
    for path, words in [
        (tmp_path / "none.png", "No such image file"),
        (tmp_path, "is a folder"),
        ("a\x00b.png", "not a usable file name"),
    ]:
        with pytest.raises(InvalidImageError, match=words):
            load_image(path)
