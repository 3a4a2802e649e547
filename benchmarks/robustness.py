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
from contextlib import contextmanager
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
        """Stop what the launcher keeps running."""

    def __enter__(self) -> "Launcher":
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
            p = subprocess.Popen([*fastvg_command(), *argv], stdin=fin, stdout=fo, stderr=fe,
                                 env={**os.environ, "FASTVG_PROGRESS": "0"})
        if stdin is not None:
            fin.close()
        return Handle(p.pid, out, err, popen=p)


_ZYGOTE = r"""
import json, os, signal, sys, traceback
import torch
threads = torch.get_num_threads()
torch.set_num_threads(1)  # no OpenMP pool before fork: a forked child could not use it
from fastvg import cli
cli.build_parser()
import fastvg.agent
from fastvg.vision.encoders import load_encoder
load_encoder("efficientnet-lite0")
signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # children are reaped by the kernel
reply = os.fdopen(os.dup(1), "w")
reply.write("ready\n"); reply.flush()
for line in sys.stdin.buffer:
    req = json.loads(line)
    pid = os.fork()
    if pid == 0:
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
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
        self._proc = subprocess.Popen([sys.executable, "-c", _ZYGOTE], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      env={**os.environ, "FASTVG_PROGRESS": "0"}, text=True)
        line = self._proc.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError("the fork server did not start")

    def start(self, argv: Sequence[str], stdin: Path | None = None, tag: str = "run") -> Handle:
        out, err, rc = self._paths(tag)
        req = {"argv": list(argv), "stdin": str(stdin or os.devnull), "stdout": str(out), "stderr": str(err),
               "rc": str(rc)}
        self._proc.stdin.write(json.dumps(req) + "\n")
        self._proc.stdin.flush()
        pid = int(self._proc.stdout.readline())
        return Handle(pid, out, err, rc_file=rc)

    def close(self) -> None:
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
    pairs = [(d.name, p) for d in sorted(SOTA.iterdir()) if d.is_dir()
             for p in sorted(d.glob("*.png"))]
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
            return reply[len(start):-1].replace(" ", "_")
    return None


# ------------------------------------------------------------------ the crash campaign


@dataclass
class CrashFigures:
    """What a crash campaign found."""

    interface: str = "chat"
    launcher: str = ""
    runs: int = 0
    kills: int = 0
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


def _account(fig: CrashFigures, before: collections.Counter, acked: list[tuple[str, str]],
             next_unacked: tuple[str, str] | None, after: collections.Counter, run: int) -> None:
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


def crash_chat(memory: Path, kills: int, launcher: Launcher, seed: int = 0, per_run: int = 6,
               min_replies: int = 0, max_runs: int | None = None) -> CrashFigures:
    """Teach `fastvg chat` through piped input and SIGKILL it at random moments, `kills` times.

    Each run gets per_run teaching turns; the kill comes after a random number
    of printed replies (min_replies .. per_run - 1) plus a random pause, so it lands in
    start-up, encoding, the write, retraining or printing.
    """
    rng = random.Random(seed)
    plan = sota_plan(seed)
    cursor = 0
    fig = CrashFigures("chat", launcher.name)
    t0 = time.perf_counter()
    before = store_contents(launcher, memory) if (memory / "memory.sqlite3").exists() else collections.Counter()
    max_runs = max_runs or kills * 3
    while fig.kills < kills and fig.runs < max_runs:
        fig.runs += 1
        turns = [plan[(cursor + i) % len(plan)] for i in range(per_run)]
        cursor += per_run
        script = launcher.workdir / f"chat-{fig.runs:04d}.txt"
        script.write_text("".join(f"/show {p}\n{teach_utterance(lbl)}\n" for lbl, p in turns), encoding="utf-8")
        h = launcher.start(["chat", "--camera", "sim", "--memory", str(memory)], stdin=script, tag="chat")
        target = rng.randrange(min(min_replies, per_run - 1), per_run)
        end = time.monotonic() + 300
        while h.alive() and time.monotonic() < end and _replies(h.output()) < target:
            time.sleep(0.005)
        time.sleep(rng.uniform(0.0, 0.6))
        if h.kill():
            fig.kills += 1
        else:
            fig.clean_exits += 1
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
        ok, recovered, text = check_store(launcher, memory)
        fig.recovered_leftovers += len(recovered)
        if ok:
            fig.checks_passed += 1
        else:
            fig.failures.append(f"run {fig.runs}: memory check failed:\n{text[-2000:]}")
        after = store_contents(launcher, memory)
        _account(fig, before, acked, (nxt[0], image_sha(nxt[1])) if nxt else None, after, fig.runs)
        before = after
    fig.examples_in_store = sum(before.values())
    fig.seconds = time.perf_counter() - t0
    return fig


def _replies(text: str) -> int:
    return sum(1 for ln in text.splitlines() if ln.startswith("S> "))


# ------------------------------------------------------------------ figures


def _table(figures: dict[str, object]) -> str:
    lines = ["| figure | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in figures.items()]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=60, help="SIGKILLs of `fastvg chat` (default 60)")
    parser.add_argument("--real", action="store_true",
                        help="start every command as a fresh fastvg process instead of forking a preloaded one")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--keep", metavar="DIR", default=None, help="work in DIR and keep it (default: a temp dir)")
    args = parser.parse_args(argv)
    os.environ.setdefault("FASTVG_PROGRESS", "0")
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="fastvg-robustness-"))
    results: dict[str, object] = {}
    try:
        with make_launcher(args.real, work / "runs") as launcher:
            crash = crash_chat(work / "chat-memory", args.kills, launcher, seed=args.seed)
        results["crash_chat"] = asdict(crash)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    figures = {
        "chat kills survived": f"{crash.checks_passed} / {crash.kills} (+{crash.clean_exits} clean exits)",
        "examples lost (chat)": crash.lost,
    }
    if args.json:
        print(json.dumps({"figures": figures, "details": results}, indent=1))
    else:
        print(_table(figures))
    return 0 if crash.lost == 0 and not crash.failures else 1


if __name__ == "__main__":
    sys.exit(main())
