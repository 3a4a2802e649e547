"""Robustness figures: kills survived, examples lost, bad inputs tried, fuzz cases run, requests under load.

    python benchmarks/robustness.py            # a table, for the README
    python benchmarks/robustness.py --json     # the same figures as JSON
    python benchmarks/robustness.py --kills 60 --load-seconds 60

It runs, on fresh memories under a temporary folder:

- the crash campaign: ``fastvg chat --camera sim --memory DIR`` is taught through
  piped input (``/show PATH`` with a SOTA image, then "This is a/an X.") and
  killed with SIGKILL at a random moment, again and again on the same memory;
  after every kill ``fastvg memory check`` must pass and every example whose
  reply ("S> ...") was printed before the kill must be in the store, checked by
  label and image checksum against ``fastvg memory list --json --examples``;
- the same while ``fastvg serve`` takes uploads over HTTP (when the web server is installed);
- the bad-input corpus (broken and odd images, odd labels) through the Python
  API, the chat, ``fastvg memory import`` and the HTTP API;
- the property-based fuzzing of the utterance parser and the dialogue policy
  (tests/test_fuzz_dialogue.py);
- the server under 8 concurrent clients mixing uploads, recognitions and forgets.

The test modules under tests/ import this file and run the same campaigns with
smaller counts. Processes are started through a :class:`Launcher`: either real
``fastvg`` processes (``--real``), or children forked from one process that has
already imported torch and loaded the encoder (the default, about ten times
cheaper to start: each child still runs ``fastvg.cli.main`` with its own stdin,
stdout, memory lock and database connection, and dies by SIGKILL as a real one
does). SOTA images: José Miguel Cano Santín, CC BY 4.0.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SOTA = Path(os.environ.get("FASTVG_SHARED", REPO.parent / "shared")) / "datasets" / "sota"

# ------------------------------------------------------------------ launching fastvg processes


@dataclass
class Handle:
    """A started fastvg process: its pid, where its output goes, how to kill and wait for it."""

    pid: int
    stdout: Path
    stderr: Path
    rc_file: Path | None = None
    popen: subprocess.Popen | None = None

    def alive(self) -> bool:
        if self.popen is not None:
            return self.popen.poll() is None
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        return True

    def kill(self) -> bool:
        """SIGKILL; True when the process was still running (a real kill, not a corpse)."""
        was_alive = self.alive() and not (self.rc_file is not None and self.rc_file.exists())
        try:
            os.kill(self.pid, signal.SIGKILL)
        except ProcessLookupError:
            return False
        self.wait(30)
        return was_alive

    def wait(self, timeout: float) -> int | None:
        """The exit status (negative signal number when killed), or None if still running after timeout."""
        if self.popen is not None:
            try:
                return self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                return None
        end = time.monotonic() + timeout
        while self.alive():
            if time.monotonic() > end:
                return None
            time.sleep(0.005)
        if self.rc_file is not None and self.rc_file.exists():
            return int(self.rc_file.read_text())
        return -signal.SIGKILL

    def output(self) -> str:
        return self.stdout.read_text(encoding="utf-8", errors="replace") if self.stdout.exists() else ""

    def errors(self) -> str:
        return self.stderr.read_text(encoding="utf-8", errors="replace") if self.stderr.exists() else ""


class Launcher:
    """Starts ``fastvg ARGV`` with stdin from a file and stdout/stderr to files."""

    name = "launcher"

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        workdir.mkdir(parents=True, exist_ok=True)
        self._n = 0
        self.handles: list[Handle] = []

    def kill_all(self) -> None:
        """SIGKILL whatever this launcher started that still runs."""
        for h in self.handles:
            if h.alive():
                h.kill()
        self.handles.clear()

    def _paths(self, tag: str) -> tuple[Path, Path, Path]:
        self._n += 1
        stem = self.workdir / f"{self._n:05d}-{tag}"
        return stem.with_suffix(".out"), stem.with_suffix(".err"), stem.with_suffix(".rc")

    def start(self, argv: Sequence[str], stdin: Path | None = None, tag: str = "run") -> Handle:
        raise NotImplementedError

    def run(self, argv: Sequence[str], timeout: float = 300, tag: str = "cmd") -> tuple[int, str, str]:
        """Run to completion: (exit status, stdout, stderr)."""
        h = self.start(argv, tag=tag)
        rc = h.wait(timeout)
        if rc is None:
            h.kill()
            raise TimeoutError(f"fastvg {' '.join(argv)} did not finish in {timeout} s")
        return rc, h.output(), h.errors()

    def close(self) -> None:
        """Stop what the launcher started and keeps running."""
        self.kill_all()

    def __enter__(self) -> Launcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def fastvg_command() -> list[str]:
    """The `fastvg` console script next to this Python, else ``python -m fastvg``."""
    script = Path(sys.executable).with_name("fastvg")
    return [str(script)] if script.exists() else [sys.executable, "-m", "fastvg"]


class SubprocessLauncher(Launcher):
    """Every command is a fresh ``fastvg`` process (the real thing; each pays its imports)."""

    name = "subprocess"

    def start(self, argv: Sequence[str], stdin: Path | None = None, tag: str = "run") -> Handle:
        out, err, _ = self._paths(tag)
        fin = open(stdin, "rb") if stdin is not None else subprocess.DEVNULL
        with open(out, "wb") as fo, open(err, "wb") as fe:
            p = subprocess.Popen(
                [*fastvg_command(), *argv], stdin=fin, stdout=fo, stderr=fe, env={**os.environ, "FASTVG_PROGRESS": "0"}
            )
        if stdin is not None:
            fin.close()
        self.handles = [h for h in self.handles if h.alive()]
        self.handles.append(Handle(p.pid, out, err, popen=p))
        return self.handles[-1]


_ZYGOTE = r"""
import json, os, signal, sys, traceback
import torch
threads = torch.get_num_threads()
torch.set_num_threads(1)  # no OpenMP pool before fork: a forked child could not use it
from fastvg import cli
cli.build_parser()
import fastvg.agent
try:
    import fastvg.interfaces.web.app, uvicorn  # noqa: E401 (fastvg serve)
except ImportError:
    pass
from fastvg.config import DEFAULT_ENCODER
from fastvg.vision.encoders import load_encoder
load_encoder(DEFAULT_ENCODER)  # what the children use: $FASTVG_ENCODER or efficientnet-lite0
signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # children are reaped by the kernel
reply = os.fdopen(os.dup(1), "w")
reply.write("ready\n"); reply.flush()
for line in sys.stdin.buffer:
    req = json.loads(line)
    pid = os.fork()
    if pid == 0:
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        try:  # die with the fork server, so that no server child outlives a test run
            import ctypes
            ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
        os.dup2(os.open(req["stdin"], os.O_RDONLY), 0)
        os.dup2(os.open(req["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), 1)
        os.dup2(os.open(req["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), 2)
        sys.stdin = open(0, "r", encoding="utf-8", closefd=False)
        sys.stdout = open(1, "w", encoding="utf-8", closefd=False)
        sys.stderr = open(2, "w", encoding="utf-8", closefd=False)
        torch.set_num_threads(threads)
        rc = 1
        try:
            rc = cli.main(req["argv"])
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        except BaseException:
            traceback.print_exc()
        try:
            sys.stdout.flush(); sys.stderr.flush()
        finally:
            tmp = req["rc"] + ".tmp"
            with open(tmp, "w") as f:
                f.write(str(rc))
            os.replace(tmp, req["rc"])
            os._exit(rc)
    reply.write(f"{pid}\n"); reply.flush()
"""


class ForkLauncher(Launcher):
    """Commands are children forked from one process that imported fastvg and torch and loaded the encoder.

    Each child runs ``fastvg.cli.main(argv)`` with its own stdin/stdout/stderr
    files, so it opens the memory, takes its lock and writes exactly as a fresh
    ``fastvg`` process does; SIGKILL ends it the same way. Only the imports are shared.
    """

    name = "fork"

    def __init__(self, workdir: Path) -> None:
        super().__init__(workdir)
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _ZYGOTE],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env={**os.environ, "FASTVG_PROGRESS": "0"},
            text=True,
        )
        line = self._proc.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError("the fork server did not start")

    def start(self, argv: Sequence[str], stdin: Path | None = None, tag: str = "run") -> Handle:
        out, err, rc = self._paths(tag)
        req = {
            "argv": list(argv),
            "stdin": str(stdin or os.devnull),
            "stdout": str(out),
            "stderr": str(err),
            "rc": str(rc),
        }
        self._proc.stdin.write(json.dumps(req) + "\n")
        self._proc.stdin.flush()
        pid = int(self._proc.stdout.readline())
        self.handles = [h for h in self.handles if h.alive()]
        self.handles.append(Handle(pid, out, err, rc_file=rc))
        return self.handles[-1]

    def close(self) -> None:
        self.kill_all()
        if self._proc.poll() is None:
            self._proc.stdin.close()
            try:
                self._proc.wait(10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()


def make_launcher(real: bool, workdir: Path) -> Launcher:
    """Real fastvg processes, or children of a fork server."""
    return SubprocessLauncher(workdir) if real else ForkLauncher(workdir)


_SHARED: ForkLauncher | None = None


def shared_fork_launcher() -> ForkLauncher:
    """One fork server per Python process (the test modules share it); stopped at exit."""
    global _SHARED
    if _SHARED is None or _SHARED._proc.poll() is not None:
        import atexit

        _SHARED = ForkLauncher(Path(tempfile.mkdtemp(prefix="fastvg-fork-")))
        atexit.register(_SHARED.close)
        atexit.register(shutil.rmtree, _SHARED.workdir, True)
    return _SHARED


# ------------------------------------------------------------------ what the store holds


def store_contents(launcher: Launcher, memory: Path) -> collections.Counter:
    """(label, image sha256) -> count, from `fastvg memory list --json --examples`."""
    rc, out, err = launcher.run(["memory", "list", "--json", "--examples", "--memory", str(memory)], tag="list")
    if rc != 0:
        raise AssertionError(f"memory list failed ({rc}): {err}")
    data = json.loads(out)
    return collections.Counter((e["label"], e["sha256"]) for e in data.get("examples", []))


def check_store(launcher: Launcher, memory: Path) -> tuple[bool, list[str], str]:
    """Run `fastvg memory check`: (exit 0, what it recovered, the whole output)."""
    rc, out, err = launcher.run(["memory", "check", "--memory", str(memory)], tag="check")
    recovered = [ln for ln in out.splitlines() if ln.startswith("recovered:")]
    return rc == 0 and "Traceback" not in err, recovered, out + err


def sota_plan(seed: int) -> list[tuple[str, Path]]:
    """Every SOTA (label, image) once, shuffled with a fixed seed."""
    pairs = [(d.name, p) for d in sorted(SOTA.iterdir()) if d.is_dir() for p in sorted(d.glob("*.png"))]
    random.Random(seed).shuffle(pairs)
    return pairs


_SHA_CACHE: dict[Path, str] = {}


def image_sha(path: Path) -> str:
    """The checksum the store gives this image (SOTA frames are 224 x 224, stored whole)."""
    if path not in _SHA_CACHE:
        from fastvg.vision.preprocess import image_hash, load_image

        _SHA_CACHE[path] = image_hash(load_image(path))
    return _SHA_CACHE[path]


def teach_utterance(label: str) -> str:
    spoken = label.replace("_", " ")
    return f"This is {'an' if spoken[0] in 'aeiou' else 'a'} {spoken}."


_STORE_REPLIES = ("Please, show me more examples of ", "I am learning ", "I am updating my systems on ")


def stored_label_of(reply: str) -> str | None:
    """The label a teaching reply says was stored, or None for any other reply."""
    for start in _STORE_REPLIES:
        if reply.startswith(start) and reply.endswith("."):
            return reply[len(start) : -1].replace(" ", "_")
    return None


# ------------------------------------------------------------------ the crash campaign


@dataclass
class CrashFigures:
    """What a crash campaign found."""

    interface: str = "chat"
    launcher: str = ""
    runs: int = 0
    kills: int = 0
    survived: int = 0
    clean_exits: int = 0
    checks_passed: int = 0
    acknowledged: int = 0
    lost: int = 0
    unacknowledged_kept: int = 0
    extra: int = 0
    recovered_leftovers: int = 0
    examples_in_store: int = 0
    seconds: float = 0.0
    failures: list[str] = field(default_factory=list)


def _check_after_kill(fig: CrashFigures, launcher: Launcher, memory: Path) -> collections.Counter:
    """Run `fastvg memory check` after a kill, record its verdict in fig, and return what the store holds."""
    ok, recovered, text = check_store(launcher, memory)
    fig.recovered_leftovers += len(recovered)
    if ok:
        fig.checks_passed += 1
    else:
        fig.failures.append(f"run {fig.runs}: memory check failed:\n{text[-2000:]}")
    return store_contents(launcher, memory)


def _account(
    fig: CrashFigures,
    before: collections.Counter,
    acked: list[tuple[str, str]],
    next_unacked: tuple[str, str] | None,
    after: collections.Counter,
    run: int,
) -> None:
    expected = before + collections.Counter(acked)
    missing = expected - after
    surplus = after - expected
    fig.lost += sum(missing.values())
    if missing:
        fig.failures.append(f"run {run}: lost {dict(missing)}")
    allowed = collections.Counter([next_unacked]) if next_unacked else collections.Counter()
    fig.unacknowledged_kept += sum((surplus & allowed).values())
    stray = surplus - allowed
    if stray:
        fig.extra += sum(stray.values())
        fig.failures.append(f"run {run}: examples nobody taught {dict(stray)}")


def crash_chat(
    memory: Path,
    kills: int,
    launcher: Launcher,
    seed: int = 0,
    per_run: int = 8,
    min_replies: int = 0,
    max_runs: int | None = None,
) -> CrashFigures:
    """Teach `fastvg chat` through piped input and SIGKILL it at random moments, `kills` times.

    Each run gets per_run teaching turns; the kill comes after a random number
    of printed replies (min_replies .. per_run / 2) plus a random pause of up to about two
    replies' time, so it lands in
    start-up, encoding, the write, retraining or printing.
    """
    rng = random.Random(seed)
    plan = sota_plan(seed)
    cursor = 0
    fig = CrashFigures("chat", launcher.name)
    t0 = time.perf_counter()
    before = store_contents(launcher, memory) if (memory / "memory.sqlite3").exists() else collections.Counter()
    max_runs = max_runs or kills * 3
    reply_time = 0.3  # seconds from one reply to the next, as last seen
    while fig.kills < kills and fig.runs < max_runs:
        fig.runs += 1
        turns = [plan[(cursor + i) % len(plan)] for i in range(per_run)]
        cursor += per_run
        script = launcher.workdir / f"chat-{fig.runs:04d}.txt"
        script.write_text("".join(f"/show {p}\n{teach_utterance(lbl)}\n" for lbl, p in turns), encoding="utf-8")
        h = launcher.start(["chat", "--camera", "sim", "--memory", str(memory)], stdin=script, tag="chat")
        target = rng.randrange(min(min_replies, per_run // 2), per_run // 2 + 1)  # leave turns to kill
        end = time.monotonic() + 300
        stamps: list[float] = []
        while h.alive() and time.monotonic() < end and len(stamps) < target:
            while len(stamps) < _replies(h.output()):
                stamps.append(time.monotonic())
            time.sleep(0.005)
        if len(stamps) >= 2:  # the pause spans about two replies at the speed this machine has now
            reply_time = 0.5 * reply_time + 0.5 * (stamps[-1] - stamps[0]) / (len(stamps) - 1)
        time.sleep(rng.uniform(0.0, 2.0 * reply_time))
        killed = h.kill()
        fig.kills += killed
        fig.clean_exits += not killed
        failures_before = len(fig.failures)
        replies = [ln[3:] for ln in h.output().splitlines() if ln.startswith("S> ")]
        acked: list[tuple[str, str]] = []
        for (lbl, path), reply in zip(turns, replies):
            said = stored_label_of(reply)
            if said != lbl:
                fig.failures.append(f"run {fig.runs}: taught {lbl}, the reply was {reply!r}")
                continue
            acked.append((lbl, image_sha(path)))
        if "Traceback" in h.errors():
            fig.failures.append(f"run {fig.runs}: traceback on stderr:\n{h.errors()[-2000:]}")
        fig.acknowledged += len(acked)
        nxt = turns[len(replies)] if len(replies) < len(turns) else None
        after = _check_after_kill(fig, launcher, memory)
        _account(fig, before, acked, (nxt[0], image_sha(nxt[1])) if nxt else None, after, fig.runs)
        fig.survived += killed and len(fig.failures) == failures_before
        before = after
    fig.examples_in_store = sum(before.values())
    fig.seconds = time.perf_counter() - t0
    return fig


def _replies(text: str) -> int:
    return sum(1 for ln in text.splitlines() if ln.startswith("S> "))


# ------------------------------------------------------------------ the bad-input corpus


@dataclass(frozen=True)
class Case:
    """One bad or odd input: what it is, where it lies (images) or its text (labels), what must happen.

    expect: "accept" (taken, converted to RGB), "refuse" (a clear error), or
    "either" (a corrupt file some decoders recover from).
    """

    name: str
    expect: str
    path: Path | None = None
    text: str | None = None
    upload: bool = True  # False: a path that is not a file to copy or send (/dev/zero, a 2 GiB sparse file)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    import struct
    import zlib

    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _png(width: int, height: int, rows: Iterator[bytes] | None = None, colour: int = 0, depth: int = 8) -> bytes:
    """A PNG streamed row by row (colour type 0 grey, 2 RGB, 4 grey + alpha, 6 RGBA; depth 8 or 16): a huge
    all-black image costs little memory to make and a few hundred KB on disk (a pixel bomb)."""
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    row_bytes = 1 + width * {0: 1, 2: 3, 4: 2, 6: 4}[colour] * depth // 8
    comp = zlib.compressobj(9)
    parts = []
    if rows is None:  # all black, compressed 1000 rows at a time
        block = bytes(row_bytes * 1000)
        rows = iter([block] * (height // 1000) + [bytes(row_bytes * (height % 1000))])
    for row in rows:
        parts.append(comp.compress(row))
    parts.append(comp.flush())
    return (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", b"".join(parts))
        + _png_chunk(b"IEND", b"")
    )


def pixel_bombs() -> dict[str, bytes]:
    """Small files that decode to tens of megapixels, each refused or decoded at reduced scale, never whole:
    name -> bytes. The 7000 x 7000 ones are those of issue 14 (143 KB RGB, 112 KB 16-bit)."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (7000, 7000), (200, 30, 30)).save(buf, format="JPEG", quality=30)
    progressive = io.BytesIO()
    Image.new("RGB", (6000, 6000), (30, 200, 30)).save(progressive, format="JPEG", quality=30, progressive=True)
    return {
        "bomb-rgb-7000.png": _png(7000, 7000, colour=2),
        "bomb-grey16-7000.png": _png(7000, 7000, colour=0, depth=16),
        "bomb-rgba-7000.png": _png(7000, 7000, colour=6),
        "bomb-7000.jpg": buf.getvalue(),
        "bomb-progressive-6000.jpg": progressive.getvalue(),
    }


def make_image_corpus(folder: Path, seed: int = 0) -> list[Case]:
    """Write the bad and odd image files, made from SOTA images, into folder; one Case per file."""
    import io

    import numpy as np
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    rng = random.Random(seed)
    src = SOTA / "apple" / "apple0.png"
    good_png = src.read_bytes()
    rgb = Image.open(src).convert("RGB")
    buf = io.BytesIO()
    rgb.save(buf, format="JPEG", quality=90)
    good_jpeg = buf.getvalue()
    cases: list[Case] = []

    def put(name: str, data: bytes, expect: str) -> None:
        (folder / name).write_bytes(data)
        cases.append(Case(name, expect, path=folder / name))

    def save(name: str, img: Image.Image, expect: str = "accept", **kw: object) -> None:
        img.save(folder / name, **kw)
        cases.append(Case(name, expect, path=folder / name))

    put("zero-bytes.png", b"", "refuse")
    put("text-not-image.png", b"This is an apple.\n" * 40, "refuse")
    put("html-not-image.jpg", b"<!doctype html><html><body>apple</body></html>\n", "refuse")
    put("random-bytes.jpg", bytes(rng.randrange(256) for _ in range(5000)), "refuse")
    put("truncated.png", good_png[: len(good_png) // 2], "refuse")
    put("truncated-header.png", good_png[:20], "refuse")
    put("truncated.jpg", good_jpeg[: len(good_jpeg) * 3 // 5], "refuse")
    broken = bytearray(good_png)
    for i in range(len(broken) // 3, len(broken) // 3 + 64):
        broken[i] ^= 0xFF
    put("corrupt-idat.png", bytes(broken), "either")
    broken = bytearray(good_jpeg)
    for i in range(len(broken) // 2, len(broken) // 2 + 200):
        broken[i] = rng.randrange(256)
    put("corrupt-scan.jpg", bytes(broken), "either")
    put("jpeg-magic-only.jpg", b"\xff\xd8\xff\xe0" + b"\x00" * 100, "refuse")
    save("one-pixel.png", Image.new("RGB", (1, 1), (255, 0, 0)), "refuse")
    save("strip-1000x1.png", Image.new("RGB", (1000, 1), (0, 255, 0)), "refuse")
    # decompression bombs: a header that claims 20,000 x 20,000, and a real all-black one (~0.4 MB on disk)
    put("bomb-header-20000.png", _png(20000, 20000, rows=iter([bytes(1 + 20000)])), "refuse")
    put("bomb-black-20000.png", _png(20000, 20000), "refuse")
    # pixel bombs within every size limit: 49 megapixels in 143 KB (RGB, 16-bit, RGBA) are refused from the
    # header; a 7000 x 7000 JPEG is decoded at 1/2 scale; a progressive one (decoded whole) is refused
    for name, data in pixel_bombs().items():
        put(name, data, "accept" if name == "bomb-7000.jpg" else "refuse")
    # paths that are not image files: a device that never ends, a 2 GiB sparse file (refused from its size)
    sparse = folder / "sparse-2GiB.png"
    with open(sparse, "wb") as f:
        f.truncate(2 * 2**30)
    cases.append(Case("sparse-2GiB.png", "refuse", path=sparse, upload=False))
    cases.append(Case("zero", "refuse", path=Path("/dev/zero"), upload=False))
    # odd but good: converted to RGB
    save("greyscale.png", rgb.convert("L"))
    save("greyscale-alpha.png", rgb.convert("LA"))
    save("rgba.png", rgb.convert("RGBA"))
    arr = np.asarray(rgb.convert("L"), dtype=np.uint16) * 257
    save("grey-16bit.png", Image.fromarray(arr))
    save("palette.png", rgb.convert("P", palette=Image.Palette.ADAPTIVE))
    save("cmyk.jpg", rgb.convert("CMYK"), format="JPEG")
    save("greyscale.jpg", rgb.convert("L"), format="JPEG")
    (folder / "png-named.jpg").write_bytes(good_png)
    cases.append(Case("png-named.jpg", "accept", path=folder / "png-named.jpg"))
    save("large-3000x2000.png", rgb.resize((3000, 2000)))
    save("tiny-16x16.png", rgb.resize((16, 16)))
    save("frames.gif", rgb.convert("P"), save_all=True, append_images=[rgb.rotate(90).convert("P")])
    return cases


_CORPUS: list[Case] | None = None


def shared_corpus() -> list[Case]:
    """The image corpus, made once per Python process in a temporary folder (the test modules share it)."""
    global _CORPUS
    if _CORPUS is None:
        import atexit

        folder = Path(tempfile.mkdtemp(prefix="fastvg-corpus-"))
        atexit.register(shutil.rmtree, folder, True)
        _CORPUS = make_image_corpus(folder)
    return _CORPUS


#: labels: path-like, control characters, right-to-left, emoji, empty, huge
LABEL_CASES = [
    Case("plain", "accept", text="apple"),
    Case("two words", "accept", text="Desk  Lamp"),
    Case("empty", "refuse", text=""),
    Case("spaces only", "refuse", text="   "),
    Case("huge", "refuse", text="x" * 5000),
    Case("just too long", "refuse", text="y" * 65),
    Case("parent path", "refuse", text="../x"),
    Case("sub path", "refuse", text="a/b"),
    Case("windows path", "refuse", text="..\\..\\windows"),
    Case("absolute path", "refuse", text="/etc/passwd"),
    Case("dot dot", "refuse", text=".."),
    Case("hidden", "refuse", text=".hidden"),
    Case("nul", "refuse", text="ap\x00ple"),
    Case("escape", "refuse", text="ap\x1b[31mple"),
    Case("bell", "refuse", text="ap\x07ple"),
    Case("rtl override", "refuse", text="\u202eelppa"),
    Case("zero width", "refuse", text="app\u200ble"),
    Case("arabic", "accept", text="تفاحة"),
    Case("hebrew", "accept", text="תפוח"),
    Case("emoji", "accept", text="🍎"),
    Case("emoji skin tone", "accept", text="👍🏽"),
    Case("emoji zwj", "either", text="👩\u200d🔬"),
    Case("cjk", "accept", text="苹果"),
    Case("combining", "accept", text="cafe\u0301"),
    Case("sql", "accept", text="apple'); DROP TABLE examples;--"),
    Case("html", "accept", text="<img src=x onerror=alert(1)>"),
]


@dataclass
class BadInputFigures:
    """What the bad-input corpus did through one channel."""

    channel: str
    tried: int = 0
    accepted: int = 0
    refused: int = 0
    failures: list[str] = field(default_factory=list)

    def record(self, case: Case, accepted: bool, message: str) -> None:
        self.tried += 1
        self.accepted += accepted
        self.refused += not accepted
        want = case.expect
        if (want == "accept" and not accepted) or (want == "refuse" and accepted):
            self.failures.append(
                f"{self.channel}: {case.name}: expected {want}, got {'accepted' if accepted else 'refused'} ({message})"
            )
        if not accepted and not clear_message(message):
            self.failures.append(f"{self.channel}: {case.name}: unclear refusal {message!r}")


def clear_message(message: str) -> bool:
    """A refusal a person can act on: a sentence, no traceback, no bare exception name."""
    return len(message.strip()) >= 15 and "Traceback" not in message and " " in message.strip()


def bad_input_api(
    memory: Path, encoder: object, images: Sequence[Case], labels: Sequence[Case] = LABEL_CASES
) -> BadInputFigures:
    """Every case through the Python API: load_image + Agent.learn, and Agent.learn / respond with odd labels."""
    import numpy as np

    from fastvg.agent import Agent
    from fastvg.errors import FastvgError
    from fastvg.vision.preprocess import load_image

    fig = BadInputFigures("python")
    good = load_image(SOTA / "banana" / "banana0.png")
    with Agent.open(memory, encoder=encoder) as agent:
        for case in images:
            try:
                frame = load_image(case.path)
                assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
                agent.learn("odd image", frame)
            except FastvgError as exc:
                fig.record(case, False, str(exc))
            else:
                fig.record(case, True, "")
        for case in labels:
            try:
                agent.learn(case.text, good)
            except FastvgError as exc:
                fig.record(case, False, str(exc))
            else:
                fig.record(case, True, "")
        for case in labels:
            reply = agent.respond(f"This is a {case.text}", good)
            fig.record(Case(f"{case.name} (said)", "either"), "store" in reply.actions, reply.text)
        rep = agent.memory.check()
        if not rep.ok:
            fig.failures.append(f"python: store check failed: {rep.problems}")
    return fig


#: label cases whose dots the utterance parser drops as punctuation ("This is a .hidden" teaches "hidden")
_PUNCTUATION_DROPPED = ("dot dot", "hidden")


def _chat_line(text: str) -> str:
    return text.replace("\r", " ").replace("\n", " ")


def bad_input_chat(
    memory: Path, launcher: Launcher, images: Sequence[Case], labels: Sequence[Case] = LABEL_CASES
) -> BadInputFigures:
    """Every case through `fastvg chat`: /show each image and teach it; teach a good image under each label."""
    fig = BadInputFigures("chat")
    good = SOTA / "banana" / "banana0.png"
    lines: list[str] = []
    for case in images:
        lines += ["/hide", f"/show {case.path}", "This is an odd image."]
    label_cases = [c for c in labels if "\n" not in (c.text or "") and "\r" not in (c.text or "")]
    for case in label_cases:
        lines += [f"/show {good}", _chat_line(f"This is a {case.text}")]
    lines += [
        "/show \x00nul-in-path.png",
        "/show /nonexistent/folder/x.png",
        "/show /",
        "/nope",
        "what is this?",
        "forget ../x",
        "forget everything",
        "no",
    ]
    script = launcher.workdir / "bad-chat.txt"
    script.write_bytes(("\n".join(lines) + "\n").encode("utf-8") + b"This is a \xff\xfe caf\xe9\nexit\n")
    h = launcher.start(["chat", "--camera", "sim", "--memory", str(memory)], stdin=script, tag="badchat")
    rc = h.wait(600)
    out, err = h.output(), h.errors()
    if rc != 0 or "Traceback" in err:
        fig.failures.append(f"chat: exit {rc}, stderr:\n{err[-3000:]}")
    replies = [ln[3:] for ln in out.splitlines() if ln.startswith("S> ")]
    i = 0
    for case in images:
        shown = replies[i] if i < len(replies) else ""
        if shown.startswith("I can't show that"):
            taught = replies[i + 1] if i + 1 < len(replies) else ""
            i += 2
            fig.record(case, False, shown)
            if stored_label_of(taught):
                fig.failures.append(f"chat: {case.name}: refused, yet something was stored ({taught!r})")
        else:
            i += 1
            fig.record(case, stored_label_of(shown) == "odd_image", shown)
    for case in label_cases:
        reply = replies[i] if i < len(replies) else ""
        i += 1
        said = case if case.name not in _PUNCTUATION_DROPPED else Case(case.name, "either", text=case.text)
        fig.record(said, stored_label_of(reply) is not None, reply)
    rest = replies[i:]
    if len(rest) < 9 or rest[-1] != "Goodbye!":
        fig.failures.append(f"chat: the last replies were {rest!r}")
    ok, _, text = check_store(launcher, memory)
    if not ok:
        fig.failures.append(f"chat: memory check failed:\n{text}")
    return fig


def bad_input_import(
    memory: Path, launcher: Launcher, images: Sequence[Case], root: Path, labels: Sequence[Case] = LABEL_CASES
) -> BadInputFigures:
    """`fastvg memory import` of a tree holding every bad image, then of trees named by each odd label."""
    fig = BadInputFigures("import")
    tree = root / "tree"
    (tree / "odd").mkdir(parents=True, exist_ok=True)
    placed = []
    for case in images:
        if case.upload:
            shutil.copyfile(case.path, tree / "odd" / case.name)
        elif case.path.is_file():  # the sparse file: made again, not copied (2 GiB of zeros)
            with open(tree / "odd" / case.name, "wb") as f:
                f.truncate(case.path.stat().st_size)
        else:
            continue  # /dev/zero cannot be a file of a tree (list_images skips non-files)
        placed.append(case)
    (tree / "banana").mkdir(exist_ok=True)
    shutil.copyfile(SOTA / "banana" / "banana1.png", tree / "banana" / "banana1.png")
    rc, out, err = launcher.run(["memory", "import", str(tree), "--memory", str(memory)], tag="import")
    if rc != 0 or "Traceback" in err:
        fig.failures.append(f"import: exit {rc}: {err[-3000:]}")
    skipped = [ln for ln in err.splitlines() if ln.startswith("skipped: ")]
    for case in placed:
        msg = next((ln for ln in skipped if case.name in ln), "")
        fig.record(case, not msg, msg)
    for n, case in enumerate(labels):
        name = case.text or ""
        sub = root / f"label-{n:02d}"
        try:
            (sub / name).mkdir(parents=True)
            shutil.copyfile(SOTA / "banana" / "banana2.png", sub / name / "banana2.png")
        except (OSError, ValueError):
            continue  # a name no file system takes ("", "a/b", NUL) cannot be a folder to import
        if (sub / name).resolve().parent != sub.resolve():
            shutil.rmtree(sub, ignore_errors=True)
            continue  # "..", "../x": the folder is not a label folder of the tree
        before = len(store_contents(launcher, memory))
        rc, out, err = launcher.run(["memory", "import", str(sub), "--memory", str(memory)], tag="import-label")
        after = len(store_contents(launcher, memory))
        if "Traceback" in err or rc not in (0, 2):
            fig.failures.append(f"import: {case.name}: exit {rc}: {err[-2000:]}")
        accepted = rc == 0 and after > before
        fig.record(case, accepted, err.strip() or out.strip())
        if rc != 0 and after != before:
            fig.failures.append(f"import: {case.name}: refused yet the store changed")
    ok, _, text = check_store(launcher, memory)
    if not ok:
        fig.failures.append(f"import: memory check failed:\n{text}")
    return fig


# ------------------------------------------------------------------ the web server


def server_available() -> bool:
    """Whether `fastvg serve` is part of this fastvg."""
    import importlib.util

    return importlib.util.find_spec("fastvg.interfaces.web.server") is not None


@dataclass
class Server:
    """A running `fastvg serve`: its process, the base URL to reach it and its token (if any)."""

    handle: Handle
    url: str
    token: str | None

    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def stop(self) -> int | None:
        """SIGTERM, as Ctrl-C would; the exit status (uvicorn re-raises the signal, so usually negative)."""
        try:
            os.kill(self.handle.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        rc = self.handle.wait(30)
        if rc is None:
            self.handle.kill()
        return rc


def start_server(launcher: Launcher, memory: Path, *args: str, timeout: float = 300) -> Server:
    """`fastvg serve --memory DIR --port 0 ARGS...`, once it prints the address it serves."""
    import re

    h = launcher.start(["serve", "--memory", str(memory), "--port", "0", *args], tag="serve")
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        out = h.output()
        m = re.search(r"open (http://\S+?):(\d+)/", out)
        if m:
            token = re.search(r"access token: (\S+)", out)
            return Server(h, f"http://127.0.0.1:{m.group(2)}", token.group(1) if token else None)
        if not h.alive():
            raise RuntimeError(f"fastvg serve exited: {h.errors()[-2000:]}")
        time.sleep(0.02)
    h.kill()
    raise TimeoutError("fastvg serve did not print its address")


def _png_bytes(path: Path) -> bytes:
    return path.read_bytes()


def crash_server(
    memory: Path, kills: int, launcher: Launcher, seed: int = 0, uploaders: int = 2, per_run: int = 8
) -> CrashFigures:
    """Upload SOTA images to `fastvg serve` (POST /api/examples) from a few clients; SIGKILL it at random.

    The clients upload without pause until the server dies; the kill comes
    after a random number (0 .. per_run - 1) of acknowledged uploads plus a
    random pause. An upload is acknowledged when its 201 response arrived;
    every acknowledged example must survive; those in flight may or may not.
    """
    import threading

    import httpx

    rng = random.Random(seed)
    plan = sota_plan(seed + 1)
    fig = CrashFigures("server", launcher.name)
    t0 = time.perf_counter()
    before = store_contents(launcher, memory) if (memory / "memory.sqlite3").exists() else collections.Counter()
    cursor = [0]
    while fig.kills < kills and fig.runs < kills * 3:
        fig.runs += 1
        srv = start_server(launcher, memory)
        acked: list[tuple[str, str]] = []
        started: list[tuple[str, str]] = []
        lock = threading.Lock()
        bad: list[str] = []

        def upload(
            srv: Server = srv,
            lock: threading.Lock = lock,
            started: list = started,
            acked: list = acked,
            bad: list = bad,
        ) -> None:
            with httpx.Client(base_url=srv.url, timeout=60) as client:
                while True:
                    with lock:
                        label, path = plan[cursor[0] % len(plan)]
                        cursor[0] += 1
                        key = (label, image_sha(path))
                        started.append(key)
                    try:
                        r = client.post(
                            "/api/examples",
                            data={"label": label},
                            files={"image": (path.name, _png_bytes(path), "image/png")},
                        )
                    except httpx.HTTPError:
                        return  # the server died under us
                    with lock:
                        if r.status_code == 201:
                            ex = r.json()["example"]
                            if (ex["label"], ex["sha256"]) != key:
                                bad.append(f"stored {ex['label']}/{ex['sha256'][:8]} for {key}")
                            acked.append(key)
                        else:
                            bad.append(f"upload answered {r.status_code}: {r.text[:200]}")

        threads = [threading.Thread(target=upload) for _ in range(uploaders)]
        for t in threads:
            t.start()
        target = rng.randrange(per_run)
        end = time.monotonic() + 300
        while time.monotonic() < end and len(acked) < target and any(t.is_alive() for t in threads):
            time.sleep(0.005)
        time.sleep(rng.uniform(0.0, 0.4))
        uploading = any(t.is_alive() for t in threads)
        killed = srv.handle.kill() and uploading
        fig.kills += killed
        fig.clean_exits += not killed
        failures_before = len(fig.failures)
        for t in threads:
            t.join(60)
        fig.failures += [f"run {fig.runs}: {b}" for b in bad]
        acked_now = list(acked)
        fig.acknowledged += len(acked_now)
        after = _check_after_kill(fig, launcher, memory)
        expected = before + collections.Counter(acked_now)
        missing = expected - after
        fig.lost += sum(missing.values())
        if missing:
            fig.failures.append(f"run {fig.runs}: lost {dict(missing)}")
        surplus = after - expected
        allowed = collections.Counter(started) - collections.Counter(acked_now)
        fig.unacknowledged_kept += sum((surplus & allowed).values())
        stray = surplus - allowed
        if stray:
            fig.extra += sum(stray.values())
            fig.failures.append(f"run {fig.runs}: examples nobody taught {dict(stray)}")
        fig.survived += killed and len(fig.failures) == failures_before
        before = after
    fig.examples_in_store = sum(before.values())
    fig.seconds = time.perf_counter() - t0
    return fig


def bad_input_http(
    memory: Path, launcher: Launcher, images: Sequence[Case], labels: Sequence[Case] = LABEL_CASES
) -> BadInputFigures:
    """Every case through the HTTP API: POST /api/examples and /api/recognise with each image,
    /api/examples and /api/chat with each label. Refusals must be 4xx JSON with a message, never 5xx."""
    import httpx

    fig = BadInputFigures("http")
    good = (SOTA / "banana" / "banana0.png").read_bytes()
    srv = start_server(launcher, memory)

    def answer(case: Case, r: httpx.Response, accepted_status: int) -> None:
        if r.status_code >= 500 or r.status_code not in (accepted_status, 400, 404, 413, 422):
            fig.failures.append(f"http: {case.name}: status {r.status_code}: {r.text[:300]}")
        try:
            body = r.json()
        except ValueError:
            fig.failures.append(f"http: {case.name}: not JSON: {r.text[:200]}")
            return
        message = "" if r.status_code == accepted_status else str(body.get("message", ""))
        fig.record(case, r.status_code == accepted_status, message)

    with httpx.Client(base_url=srv.url, timeout=120) as http:
        for case in images:
            if not case.upload:
                continue
            data = case.path.read_bytes()
            answer(
                case,
                http.post(
                    "/api/examples",
                    data={"label": "odd image"},
                    files={"image": (case.name, data, "application/octet-stream")},
                ),
                201,
            )
            answer(
                Case(f"{case.name} (recognise)", case.expect),
                http.post("/api/recognise", files={"image": (case.name, data, "application/octet-stream")}),
                200,
            )
        for case in labels:
            answer(
                case,
                http.post(
                    "/api/examples", data={"label": case.text}, files={"image": ("banana0.png", good, "image/png")}
                ),
                201,
            )
            r = http.post(
                "/api/chat",
                data={"text": f"This is a {case.text}"},
                files={"image": ("banana0.png", good, "image/png")},
            )
            said = Case(f"{case.name} (chat)", "either")
            if r.status_code == 200:
                fig.record(said, "store" in r.json()["actions"], r.json()["text"])
            elif r.status_code == 422:  # e.g. longer than the field allows
                fig.record(said, False, r.json().get("message", ""))
            else:
                fig.failures.append(f"http: chat {case.name}: {r.status_code} {r.text[:300]}")
        for case, r in [
            (Case("no image field", "refuse"), http.post("/api/examples", data={"label": "x"})),
            (
                Case("no label field", "refuse"),
                http.post("/api/examples", files={"image": ("b.png", good, "image/png")}),
            ),
            (Case("json body", "refuse"), http.post("/api/examples", json={"label": "x"})),
            (Case("empty chat", "refuse"), http.post("/api/chat", data={"text": ""})),
        ]:
            answer(case, r, 201 if "chat" not in case.name else 200)
    rc = srv.stop()
    if (rc is not None and rc > 0) or "Traceback" in srv.handle.errors():
        fig.failures.append(f"http: serve exited {rc}: {srv.handle.errors()[-3000:]}")
    ok, _, text = check_store(launcher, memory)
    if not ok:
        fig.failures.append(f"http: memory check failed:\n{text}")
    return fig


#: characters a terminal acts on: escape, bell, other C0/C1 controls, bidi overrides and isolates, zero widths
_TERMINAL_CONTROLS = set(map(chr, [*range(9), *range(11, 32), *range(0x7F, 0xA0)])) | set(
    "\u200b\u200c\u200d\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069"
)
#: a zip member name that sets the window title, clears the screen and prints a fake failure, reversed
ESCAPE_MEMBER = "apple/\x1b]0;pwned\x07\x1b[2J\x1b[1;31mmemory check FAILED\x1b[0m\u202egnp.png"


def _zip_bytes(members: dict[str, bytes]) -> bytes:
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def deep_json(depth: int = 100_000) -> bytes:
    """A JSON document nested depth deep (Python's parser gives up near 1,000 levels, with RecursionError)."""
    return b'{"examples": ' + b"[" * depth + b"]" * depth + b"}"


def hostile_http(memory: Path, launcher: Launcher) -> BadInputFigures:
    """Requests crafted against the server, each answered 4xx or handled, never 5xx, a dropped socket or harm:

    a zip whose member names carry terminal escape sequences (imported; `fastvg memory list --examples`
    must then print none), a zip with a manifest.json nested 100,000 deep, a 13 KB zip of ten 7000 x 7000
    PNGs, state-changing requests and a WebSocket from ``Origin: null`` (a sandboxed iframe, a file:// page),
    and a WebSocket message nested 100,000 deep.
    """
    import httpx

    fig = BadInputFigures("http-hostile")
    good = (SOTA / "banana" / "banana0.png").read_bytes()
    srv = start_server(launcher, memory)

    def post_zip(case: Case, data: bytes) -> dict:
        r = http.post("/api/import", files={"archive": ("a.zip", data, "application/zip")})
        if r.status_code >= 500 or r.status_code not in (200, 400, 413, 422):
            fig.failures.append(f"http-hostile: {case.name}: status {r.status_code}: {r.text[:300]}")
            return {}
        body = r.json()
        if r.status_code != 200:
            fig.record(case, False, str(body.get("message", "")))
            return {}
        refused = body.get("refused") or [""]
        fig.record(case, body.get("added", 0) > 0, refused[0])
        return body

    with httpx.Client(base_url=srv.url, timeout=300) as http:
        post_zip(Case("zip member names with escape sequences", "accept"), _zip_bytes({ESCAPE_MEMBER: good}))
        post_zip(
            Case("zip with manifest.json nested 100,000 deep", "refuse"),
            _zip_bytes({"manifest.json": deep_json(), "apple/a.png": good}),
        )
        bomb = _png(7000, 7000, colour=2)
        post_zip(
            Case("13 KB zip of ten 7000 x 7000 PNGs", "refuse"), _zip_bytes({f"bomb/{i}.png": bomb for i in range(10)})
        )
        for case, r in [
            (
                Case("Origin: null chat (forget everything)", "refuse"),
                http.post("/api/chat", data={"text": "forget everything"}, headers={"Origin": "null"}),
            ),
            (
                Case("Origin: null upload", "refuse"),
                http.post(
                    "/api/examples",
                    data={"label": "iframe"},
                    headers={"Origin": "null"},
                    files={"image": ("b.png", good, "image/png")},
                ),
            ),
            (Case("Origin: null forget", "refuse"), http.delete("/api/labels/apple", headers={"Origin": "null"})),
        ]:
            if r.status_code >= 500:
                fig.failures.append(f"http-hostile: {case.name}: status {r.status_code}: {r.text[:300]}")
            try:
                message = str(r.json().get("message", ""))
            except ValueError:
                message = r.text
            fig.record(case, r.status_code < 400, message)
        labels = {x["label"] for x in http.get("/api/labels").json()["labels"]}
        if "iframe" in labels:
            fig.failures.append("http-hostile: an upload from Origin: null was stored")
    _hostile_websockets(fig, srv)
    rc = srv.stop()
    if (rc is not None and rc > 0) or "Traceback" in srv.handle.errors():
        fig.failures.append(f"http-hostile: serve exited {rc}: {srv.handle.errors()[-3000:]}")
    rc, out, err = launcher.run(["memory", "list", "--examples", "--memory", str(memory)], tag="list-escapes")
    shown = set(out + err) & _TERMINAL_CONTROLS
    if rc != 0 or shown:
        fig.failures.append(
            f"http-hostile: memory list --examples exit {rc}, printed controls "
            f"{sorted(map(hex, map(ord, shown)))}: {out[-500:]!r}"
        )
    ok, _, text = check_store(launcher, memory)
    if not ok:
        fig.failures.append(f"http-hostile: memory check failed:\n{text}")
    return fig


def _hostile_websockets(fig: BadInputFigures, srv: Server) -> None:
    """A WebSocket from Origin: null must be refused; a message nested 100,000 deep answered, or closed properly."""
    from websockets.exceptions import ConnectionClosed, InvalidStatus
    from websockets.sync.client import connect

    ws_url = srv.url.replace("http://", "ws://") + "/api/ws"
    case = Case("WebSocket from Origin: null", "refuse")
    try:
        with connect(ws_url, origin="null", open_timeout=30) as ws:
            hello = json.loads(ws.recv(timeout=30))
            fig.record(case, True, str(hello)[:100])
    except InvalidStatus as exc:
        fig.record(case, False, f"the handshake was refused with status {exc.response.status_code}")
    except (OSError, TimeoutError, ConnectionClosed) as exc:
        fig.failures.append(f"http-hostile: {case.name}: {type(exc).__name__}: {exc}")
    case = Case("WebSocket message nested 100,000 deep", "refuse")
    try:
        with connect(ws_url, origin=srv.url, open_timeout=30, max_size=None) as ws:
            ws.recv(timeout=30)  # hello
            ws.send("[" * 100_000 + "]" * 100_000)
            try:
                reply = json.loads(ws.recv(timeout=60))
            except ConnectionClosed as exc:
                if exc.rcvd is None:
                    fig.failures.append(f"http-hostile: {case.name}: the socket was dropped without a close frame")
                else:
                    fig.record(
                        case,
                        False,
                        f"the server closed the socket: {exc.rcvd.code} {exc.rcvd.reason or 'the message was refused'}",
                    )
                return
            if reply.get("type") == "error" and int(reply.get("status", 500)) < 500:
                fig.record(case, False, str(reply.get("message", "")))
            else:
                fig.failures.append(f"http-hostile: {case.name}: replied {str(reply)[:300]}")
            ws.send(json.dumps({"type": "chat", "id": 1, "text": "what do you know?"}))  # still usable
            while (msg := json.loads(ws.recv(timeout=60))).get("id") != 1:
                pass
            if msg.get("type") != "reply":
                fig.failures.append(f"http-hostile: after the deep message the socket answered {str(msg)[:200]}")
    except (OSError, TimeoutError, InvalidStatus) as exc:
        fig.failures.append(f"http-hostile: {case.name}: {type(exc).__name__}: {exc}")
    except ConnectionClosed as exc:
        fig.failures.append(f"http-hostile: {case.name}: closed ({exc})")


@dataclass
class BombFigures:
    """The server under clients that send only pixel bombs: what it answered and its peak memory."""

    clients: int = 0
    seconds: float = 0.0
    requests: int = 0
    by_status: dict[str, int] = field(default_factory=dict)
    rss_start_mb: float = 0.0
    rss_peak_mb: float = 0.0
    limit_mb: float = 1024.0
    failures: list[str] = field(default_factory=list)


def bomb_load(
    memory: Path, launcher: Launcher, clients: int = 8, seconds: float = 30.0, seed: int = 0, limit_mb: float = 1024.0
) -> BombFigures:
    """`clients` threads sending nothing but pixel bombs (issue 14's, and a 4096 x 4096 RGBA PNG at the pixel limit,
    which is decoded) to /api/recognise, /api/examples, /api/chat and as bursts of 8 WebSocket frames; the
    server's peak resident memory (VmHWM) must stay under limit_mb. Every answer must be 2xx or 4xx
    (a 503 "busy" for frames is allowed), never a 5xx or a dropped connection."""
    import base64
    import threading

    import httpx
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    from fastvg.measure import rss_mb

    side = 4096
    bombs = {**pixel_bombs(), "limit-rgba-4096.png": _png(side, side, colour=6)}
    names = sorted(bombs)
    urls = {n: "data:image/png;base64," + base64.b64encode(bombs[n]).decode() for n in names}
    fig = BombFigures(clients=clients, limit_mb=limit_mb)
    statuses: collections.Counter = collections.Counter()
    lock = threading.Lock()
    srv = start_server(launcher, memory)
    fig.rss_start_mb = rss_mb(srv.handle.pid, "VmRSS")
    stop_at = time.monotonic() + seconds
    ws_url = srv.url.replace("http://", "ws://") + "/api/ws"

    def note(kind: str, status: int, text: str = "") -> None:
        with lock:
            statuses[f"{kind} {status}"] += 1
            if status >= 500 and not (kind == "ws" and status == 503):
                fig.failures.append(f"bombs: {kind} answered {status}: {text[:300]}")

    def client(me: int) -> None:
        rng = random.Random(seed * 100 + me)
        with httpx.Client(base_url=srv.url, timeout=300) as http:
            while time.monotonic() < stop_at:
                name = rng.choice(names)
                files = {"image": (name, bombs[name], "application/octet-stream")}
                roll = rng.random()
                try:
                    if roll < 0.3:
                        r = http.post("/api/recognise", files=files)
                        note("recognise", r.status_code, r.text)
                    elif roll < 0.55:
                        r = http.post("/api/examples", data={"label": "bomb"}, files=files)
                        note("upload", r.status_code, r.text)
                    elif roll < 0.7:
                        r = http.post("/api/chat", data={"text": "what is this?"}, files=files)
                        note("chat", r.status_code, r.text)
                    else:
                        with connect(ws_url, origin=srv.url, open_timeout=60, max_size=None) as ws:
                            ws.recv(timeout=60)
                            for i in range(8):
                                ws.send(json.dumps({"type": "frame", "id": i, "image": urls[rng.choice(names)]}))
                            for _ in range(8):
                                msg = json.loads(ws.recv(timeout=300))
                                note("ws", int(msg.get("status", 200)) if msg.get("type") == "error" else 200, str(msg))
                except (httpx.HTTPError, OSError, TimeoutError, ConnectionClosed) as exc:
                    with lock:
                        fig.failures.append(f"bombs: {type(exc).__name__}: {exc}")
                    return

    peak = [0.0]
    done = threading.Event()

    def watch() -> None:  # VmHWM is kept by the kernel; this only catches the last value before a crash
        # (rss_mb is NaN once the server is gone: max() keeps the peak already seen)
        while not done.wait(0.5):
            peak[0] = max(peak[0], rss_mb(srv.handle.pid, "VmHWM"))

    watcher = threading.Thread(target=watch)
    watcher.start()
    t0 = time.perf_counter()
    threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    fig.seconds = time.perf_counter() - t0
    fig.rss_peak_mb = max(peak[0], rss_mb(srv.handle.pid, "VmHWM"))
    done.set()
    watcher.join()
    fig.by_status = dict(sorted(statuses.items()))
    fig.requests = sum(statuses.values())
    if not fig.rss_peak_mb:
        fig.failures.append("bombs: the server's peak memory could not be read (no /proc?)")
    elif fig.rss_peak_mb >= limit_mb:
        fig.failures.append(
            f"bombs: the server's peak resident memory was {fig.rss_peak_mb:.0f} MB, over the {limit_mb:.0f} MB target"
        )
    rc = srv.stop()
    if (rc is not None and rc > 0) or "Traceback" in srv.handle.errors():
        fig.failures.append(f"bombs: serve exited {rc}: {srv.handle.errors()[-2000:]}")
    ok, _, text = check_store(launcher, memory)
    if not ok:
        fig.failures.append(f"bombs: memory check failed:\n{text}")
    return fig


@dataclass
class LoadFigures:
    """What the server did under concurrent clients."""

    clients: int = 0
    seconds: float = 0.0
    requests: int = 0
    by_kind: dict[str, int] = field(default_factory=dict)
    intended_errors: int = 0
    failures: list[str] = field(default_factory=list)
    final_counts: dict[str, int] = field(default_factory=dict)
    consistent: bool = False

    @property
    def requests_per_second(self) -> float:
        return self.requests / self.seconds if self.seconds else 0.0


LOAD_LABELS = ("apple", "banana", "cup", "desk_lamp", "rubber_duck")


def server_load(
    memory: Path, launcher: Launcher, clients: int = 8, seconds: float = 60.0, seed: int = 0
) -> LoadFigures:
    """`clients` threads mixing uploads, recognitions, label listings and forgets against one `fastvg serve`.

    Intended errors: 404 for forgetting a label that another client just
    forgot. Anything else that is not 2xx is a failure. At the end, for every
    label: uploads acknowledged - examples the forgets removed = examples in the
    store, as the API, `fastvg memory list` and `fastvg memory check` see it.
    """
    import threading

    import httpx

    fig = LoadFigures(clients=clients)
    images = {lbl: sorted((SOTA / lbl).glob("*.png")) for lbl in LOAD_LABELS}
    uploaded: collections.Counter = collections.Counter()
    removed: collections.Counter = collections.Counter()
    kinds: collections.Counter = collections.Counter()
    lock = threading.Lock()
    srv = start_server(launcher, memory)
    stop_at = time.monotonic() + seconds

    def client(me: int) -> None:
        rng = random.Random(seed * 100 + me)
        with httpx.Client(base_url=srv.url, timeout=120) as http:
            while time.monotonic() < stop_at:
                roll = rng.random()
                label = rng.choice(LOAD_LABELS)
                path = rng.choice(images[label])
                if roll < 0.45:
                    kind = "upload"
                    r = http.post(
                        "/api/examples",
                        data={"label": label},
                        files={"image": (path.name, path.read_bytes(), "image/png")},
                    )
                    ok = r.status_code == 201
                elif roll < 0.8:
                    kind = "recognise"
                    r = http.post("/api/recognise", files={"image": (path.name, path.read_bytes(), "image/png")})
                    ok = r.status_code == 200 and _scores_ok(r.json())
                elif roll < 0.9:
                    kind = "labels"
                    r = http.get("/api/labels")
                    ok = r.status_code == 200
                else:
                    kind = "forget"
                    r = http.delete(f"/api/labels/{label}")
                    ok = r.status_code in (200, 404)
                with lock:
                    kinds[kind] += 1
                    if kind == "upload" and ok:
                        uploaded[r.json()["label"]] += 1
                    if kind == "forget" and r.status_code == 200:
                        removed[r.json()["label"]] += r.json()["removed"]
                    if kind == "forget" and r.status_code == 404:
                        fig.intended_errors += 1
                    if not ok:
                        fig.failures.append(f"{kind} {label}: {r.status_code} {r.text[:300]}")

    t0 = time.perf_counter()
    threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    fig.seconds = time.perf_counter() - t0
    fig.by_kind = dict(kinds)
    fig.requests = sum(kinds.values())
    with httpx.Client(base_url=srv.url, timeout=60) as http:
        api_counts = {x["label"]: x["count"] for x in http.get("/api/labels").json()["labels"]}
    rc = srv.stop()
    if (rc is not None and rc > 0) or "Traceback" in srv.handle.errors():
        fig.failures.append(f"serve exited {rc}: {srv.handle.errors()[-2000:]}")
    ok, _, text = check_store(launcher, memory)
    if not ok:
        fig.failures.append(f"memory check failed:\n{text}")
    listed = collections.Counter()
    for (lbl, _), n in store_contents(launcher, memory).items():
        listed[lbl] += n
    expected = {lbl: uploaded[lbl] - removed[lbl] for lbl in LOAD_LABELS if uploaded[lbl] - removed[lbl]}
    fig.final_counts = dict(listed)
    fig.consistent = expected == dict(listed) == api_counts
    if not fig.consistent:
        fig.failures.append(f"counts differ: uploads-forgets {expected}, memory list {dict(listed)}, API {api_counts}")
    return fig


def _scores_ok(body: dict) -> bool:
    preds = body.get("predictions", [])
    scores = [p["score"] for p in preds]
    # each score is that label's own calibrated chance of being right (fewshot/calibration.py), so a row
    # need not sum to one; each is a probability and they come best first
    return (
        all(0.0 <= s <= 1.0 for s in scores)
        and scores == sorted(scores, reverse=True)
        and {p["label"] for p in preds} <= set(LOAD_LABELS)
    )


# ------------------------------------------------------------------ figures


def _table(figures: dict[str, object]) -> str:
    lines = ["| figure | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in figures.items()]
    return "\n".join(lines)


def run_fuzz(scale: int) -> tuple[int, list[str]]:
    """Run tests/test_fuzz_dialogue.py's properties with scale times their default cases: (cases, failures)."""
    os.environ["FASTVG_FUZZ_SCALE"] = str(scale)
    sys.path.insert(0, str(REPO / "tests"))
    import test_fuzz_dialogue as fuzz

    failures = []
    for name in (
        "test_parser_never_raises",
        "test_policy_always_answers_in_a_spec_form",
        "test_conversations_stay_in_spec_forms",
        "test_reply_forms_reject_other_text",
    ):
        try:
            getattr(fuzz, name)()
        except Exception as exc:  # a failing property is a figure, not a crash of this script
            failures.append(f"{name}: {type(exc).__name__}: {str(exc)[:2000]}")
    return sum(fuzz.CASES.values()), failures


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=60, help="SIGKILLs of `fastvg chat` (default 60)")
    parser.add_argument("--server-kills", type=int, default=50, help="SIGKILLs of `fastvg serve` (default 50)")
    parser.add_argument("--load-seconds", type=float, default=60.0, help="length of the load test (default 60)")
    parser.add_argument("--clients", type=int, default=8, help="concurrent clients in the load test (default 8)")
    parser.add_argument(
        "--bomb-seconds",
        type=float,
        default=30.0,
        help="length of the pixel-bomb test, by --clients clients (default 30)",
    )
    parser.add_argument("--fuzz-scale", type=int, default=5, help="times the fuzz tests' default cases (default 5)")
    parser.add_argument(
        "--real",
        action="store_true",
        help="start every command as a fresh fastvg process instead of forking a preloaded one",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--keep", metavar="DIR", default=None, help="work in DIR and keep it (default: a temp dir)")
    args = parser.parse_args(argv)
    os.environ.setdefault("FASTVG_PROGRESS", "0")
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="fastvg-robustness-"))
    work.mkdir(parents=True, exist_ok=True)
    details: dict[str, object] = {}
    failures: list[str] = []
    figures: dict[str, object] = {}
    server = server_available()
    t0 = time.perf_counter()
    try:
        with make_launcher(args.real, work / "runs") as launcher:
            crash = crash_chat(work / "chat-memory", args.kills, launcher, seed=args.seed)
            details["crash_chat"] = asdict(crash)
            failures += crash.failures
            figures["`fastvg chat` SIGKILLs survived (store check passed, nothing acknowledged lost)"] = (
                f"{crash.survived} / {crash.kills}"
            )
            lost, acked = crash.lost, crash.acknowledged
            if server:
                scrash = crash_server(work / "serve-memory", args.server_kills, launcher, seed=args.seed)
                details["crash_server"] = asdict(scrash)
                failures += scrash.failures
                figures["`fastvg serve` SIGKILLs during uploads survived"] = f"{scrash.survived} / {scrash.kills}"
                lost, acked = lost + scrash.lost, acked + scrash.acknowledged
            figures["acknowledged examples lost"] = f"{lost} of {acked}"
            corpus = make_image_corpus(work / "corpus", seed=args.seed)
            from fastvg.vision.encoders import load_encoder

            channels = [
                bad_input_api(work / "bad-api", load_encoder("efficientnet-lite0"), corpus),
                bad_input_chat(work / "bad-chat", launcher, corpus),
                bad_input_import(work / "bad-import", launcher, corpus, work / "trees"),
            ]
            if server:
                channels.append(bad_input_http(work / "bad-http", launcher, corpus))
                channels.append(hostile_http(work / "hostile-http", launcher))
            details["bad_input"] = [asdict(c) for c in channels]
            for c in channels:
                failures += c.failures
            tried = sum(c.tried for c in channels)
            figures["bad inputs tried"] = (
                f"{tried} ({len(corpus)} files, {len(LABEL_CASES)} labels, "
                f"{sum(c.tried for c in channels if c.channel == 'http-hostile')} crafted requests, through "
                f"{', '.join(c.channel for c in channels)}): {sum(c.accepted for c in channels)} accepted, "
                f"{sum(c.refused for c in channels)} refused clearly, "
                f"{sum(len(c.failures) for c in channels)} mishandled"
            )
            if server:
                load = server_load(
                    work / "load-memory", launcher, clients=args.clients, seconds=args.load_seconds, seed=args.seed
                )
                details["load"] = {**asdict(load), "requests_per_second": load.requests_per_second}
                failures += load.failures
                kinds = ", ".join(f"{v} {k}" for k, v in sorted(load.by_kind.items()))
                figures["requests served under load"] = (
                    f"{load.requests} in {load.seconds:.0f} s by {load.clients} clients ({kinds}); "
                    f"{len(load.failures)} unintended errors, {load.intended_errors} intended 404s; "
                    f"final counts {'consistent' if load.consistent else 'INCONSISTENT'}"
                )
                bombs = bomb_load(
                    work / "bomb-memory", launcher, clients=args.clients, seconds=args.bomb_seconds, seed=args.seed
                )
                details["bombs"] = asdict(bombs)
                failures += bombs.failures
                answered = ", ".join(f"{v} x {k}" for k, v in bombs.by_status.items())
                figures["server peak memory, clients sending only pixel bombs"] = (
                    f"{bombs.rss_peak_mb:.0f} MB (target < {bombs.limit_mb:.0f} MB; {bombs.rss_start_mb:.0f} MB "
                    f"at start), {bombs.requests} answers in {bombs.seconds:.0f} s by {bombs.clients} clients "
                    f"({answered}); {len(bombs.failures)} failures"
                )
        cases, fuzz_failures = run_fuzz(args.fuzz_scale)
        failures += fuzz_failures
        figures["fuzz cases run (parser, policy, conversation turns)"] = (
            f"{cases}, {len(fuzz_failures)} failing properties"
        )
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    details["failures"] = failures
    details["seconds"] = round(time.perf_counter() - t0, 1)
    details["launcher"] = "subprocess" if args.real else "fork"
    if args.json:
        print(json.dumps({"figures": figures, "details": details}, indent=1, ensure_ascii=False))
    else:
        print(_table(figures))
        print(
            f"\n({details['seconds']} s; processes: {details['launcher']}; "
            f"{len(failures)} failures{': ' + failures[0][:500] if failures else ''})"
        )
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())
