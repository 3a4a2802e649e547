"""The embedded store: every labelled example with its image file, label, features, time and source.

Layout of a memory directory::

    memory.sqlite3     examples and features (SQLite, WAL, synchronous=FULL)
    images/<uid>.png   one lossless PNG per example
    images/.tmp/       files being written; never referenced by a row
    features/<enc>.f32 snapshot of the feature matrix, rows in store order, for opening
                       large memories fast; <enc>.json says which examples it covers.
                       A cache of the database, never the truth: ignored when it disagrees.
    lock               held (flock) by the one process that may write

The directory and its folders are private to the user (0700), its files too
(0600): they are photos of someone's home. A writable open tightens an older
memory's folders and top-level files when this user owns them.

A write is atomic: the PNG is written to .tmp, fsynced and renamed into
images/ before the row that names it commits. A crash can therefore leave an
image without a row (an unfinished write, whose reply was never given), never a
row without its image; opening the memory for writing removes such leftovers.
"""

from __future__ import annotations

import fcntl
import hashlib
import itertools
import json
import os
import shutil
import sqlite3
import stat
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fastvg.errors import (
    FastvgError,
    InvalidImageError,
    MemoryCorruptError,
    MemoryInUseError,
)
from fastvg.memory.imagefolder import scan_imagefolder
from fastvg.memory.labels import clean_text, normalise_label
from fastvg.progress import bar
from fastvg.vision.cache import SCHEMA as FEATURES_SCHEMA
from fastvg.vision.cache import FeatureCache
from fastvg.vision.encoders import Encoder, feature_key
from fastvg.vision.preprocess import encode_png, fit_within, image_hash, load_image, validate_frame

SCHEMA_VERSION = 1
#: Seconds a read-only open waits for a store another process is creating: the writer makes the file, then
#: turns on WAL and writes the schema, and a read-only connection in between finds no tables, or a WAL
#: index it may not build ("attempt to write a readonly database"). Creation takes milliseconds.
READABLE_WAIT_S = 5.0
#: Memories with at least this many examples keep a feature snapshot (below it SQLite alone is fast).
SNAPSHOT_MIN_EXAMPLES = 2000
#: Frames larger than this on their long side are stored downscaled (a camera frame is kept whole).
MAX_STORED_SIDE = 1024
#: More features to store with a batch of an import, given its frames and labels: per row, features per
#: encoder name (the agent's region views, Agent.stored_views).
MoreFeatures = Callable[[Sequence[np.ndarray], Sequence[str]], list[dict[str, np.ndarray]]]
#: What a memory directory holds; a folder holding anything else and no memory.sqlite3 is not a memory.
MEMORY_NAMES = frozenset(
    {
        "memory.sqlite3",
        "memory.sqlite3-wal",
        "memory.sqlite3-shm",
        "memory.sqlite3-journal",
        "images",
        "features",
        "lock",
    }
)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS examples (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    uid TEXT NOT NULL UNIQUE,
    label TEXT NOT NULL,
    image TEXT NOT NULL,
    image_sha256 TEXT NOT NULL,
    width INTEGER NOT NULL,
    height INTEGER NOT NULL,
    created REAL NOT NULL,
    source TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS examples_label ON examples(label);
CREATE INDEX IF NOT EXISTS examples_hash ON examples(image_sha256);
"""


@dataclass(frozen=True)
class Example:
    """One labelled frame as stored."""

    id: int
    uid: str
    label: str
    image: str
    image_sha256: str
    width: int
    height: int
    created: float
    source: str

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form (the image path is relative to the memory directory)."""
        return {
            "id": self.id,
            "uid": self.uid,
            "label": self.label,
            "image": self.image,
            "sha256": self.image_sha256,
            "width": self.width,
            "height": self.height,
            "created": self.created,
            "source": self.source,
        }


@dataclass
class CheckReport:
    """What `memory check` found; ok only when files, rows and features agree."""

    examples: int = 0
    labels: int = 0
    encoders: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    recovered: list[str] = field(default_factory=list)
    in_flight: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


@dataclass(frozen=True)
class ImportReport:
    """What an ImageFolder import did."""

    added: int
    skipped_duplicates: int
    refused: list[str]
    labels: dict[str, int]
    #: (what, why) of the tree's folders and files that were not images of a label (ImageFolderTree.left_out)
    left_out: list[tuple[str, str]] = field(default_factory=list)


_COLUMNS = "seq, uid, label, image, image_sha256, width, height, created, source"


def _row_to_example(row: Sequence[object]) -> Example:
    return Example(*row)  # type: ignore[arg-type]


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _private_file(path: str, flags: int) -> int:
    """open()'s opener for the memory's files: created readable by this user only."""
    return os.open(path, flags, 0o600)


def _tighten(path: Path, mode: int) -> None:
    """Take group and other permissions away from one of the memory's paths, when this user owns it."""
    try:
        st = os.lstat(path)
        if stat.S_ISLNK(st.st_mode) or st.st_uid != os.geteuid() or not stat.S_IMODE(st.st_mode) & ~mode:
            return
        os.chmod(path, mode)
    except OSError:
        pass  # a file system without permissions (FAT, some mounts): nothing to tighten


def memory_dir_state(directory: str | Path) -> str:
    """What a --memory path is: "missing", "file" (not a folder), "empty", "memory" (it has
    memory.sqlite3, or only what a memory holds) or "other" (a folder of other things)."""
    d = Path(directory).expanduser()
    if not d.exists():
        return "missing"
    if not d.is_dir():
        return "file"
    if (d / "memory.sqlite3").exists():
        return "memory"
    try:
        with os.scandir(d) as entries:
            names = [e.name for e in itertools.islice(entries, 1000)]
    except OSError:
        return "other"
    if not names:
        return "empty"
    return "memory" if set(names) <= MEMORY_NAMES else "other"


def _wait_until_readable(conn: sqlite3.Connection, directory: Path) -> None:
    """Return once a read-only connection can read the store's schema; FastvgError (and the connection
    closed) when it still cannot after READABLE_WAIT_S."""
    deadline = time.monotonic() + READABLE_WAIT_S
    while True:
        try:
            if conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone() is not None:
                return
            problem = "its schema is not written yet"
        except sqlite3.OperationalError as exc:
            problem = str(exc)
        if time.monotonic() >= deadline:
            conn.close()
            raise FastvgError(
                f"The memory {directory} cannot be read yet ({problem}): another fastvg may be creating it. "
                "Try again in a moment."
            ) from None
        time.sleep(0.05)


def _foreign(d: Path) -> str:
    """The refusal for a folder that holds other things and no memory."""
    with os.scandir(d) as entries:
        names = sorted(e.name for e in itertools.islice(entries, 50) if e.name not in MEMORY_NAMES)
    shown = ", ".join(repr(n) for n in names[:3]) + (", ..." if len(names) > 3 else "")
    return (
        f"{d} is not a fastvg memory: it holds other files ({shown}). fastvg will not turn it into one; "
        "pass a new or empty folder to --memory, or the folder of an existing memory."
    )


def _prepared(frame: np.ndarray, label: str) -> tuple[str, np.ndarray, str]:
    """(stored label, stored frame, its hash) of a frame to add: the label normalised, the frame
    validated and shrunk to the stored size. Raises InvalidLabelError / InvalidImageError."""
    label = normalise_label(label)
    frame = fit_within(validate_frame(frame), MAX_STORED_SIDE)
    return label, frame, image_hash(frame)


def _rowid(cur: sqlite3.Cursor) -> int:
    """The id SQLite gave the row an INSERT just added (always set after a successful INSERT)."""
    assert cur.lastrowid is not None, "an INSERT always sets lastrowid"
    return int(cur.lastrowid)


class Memory:
    """The one owner of an agent's knowledge on disk. Open with :meth:`open`; use as a context manager."""

    def __init__(self, directory: Path, conn: sqlite3.Connection, lock_fd: int | None) -> None:
        self.directory = directory
        self.images_dir = directory / "images"
        self._conn = conn
        self._lock_fd = lock_fd
        self.readonly = lock_fd is None
        self.features = FeatureCache(conn)
        self.recovered: list[str] = []
        # label -> count, kept by a writable memory (the only writer, under the lock); None when unknown
        self._counts: dict[str, int] | None = None

    # ----------------------------------------------------------------- opening
    @classmethod
    def open(cls, directory: str | Path, readonly: bool = False) -> Memory:
        """Open (creating if needed) the memory in directory.

        Writable opens take the directory's lock: a second writer gets
        MemoryInUseError. Read-only opens take no lock and never change the store.
        A path that is a file, or a folder of other things that holds no memory,
        is refused (FastvgError), never turned into a memory.
        """
        d = Path(directory).expanduser()
        state = memory_dir_state(d)
        if state == "file":
            raise FastvgError(f"{d} is a file, not a memory directory; pass a folder to --memory.")
        if state == "other":
            raise FastvgError(_foreign(d))
        db = d / "memory.sqlite3"
        if readonly:
            if not db.exists():
                raise FastvgError(f"No memory at {d}: nothing has been taught there yet.")
            conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30, check_same_thread=False)
            _wait_until_readable(conn, d)
            return cls(d, conn, None)
        try:
            d.mkdir(mode=0o700, parents=True, exist_ok=True)
            (d / "images").mkdir(mode=0o700, exist_ok=True)
            (d / "images" / ".tmp").mkdir(mode=0o700, exist_ok=True)
        except OSError as exc:
            raise FastvgError(f"Cannot create the memory directory {d}: {exc.strerror}.") from None
        lock_fd = os.open(d / "lock", os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(lock_fd, 32, 0).decode(errors="replace").strip() or "another process"
            os.close(lock_fd)
            raise MemoryInUseError(
                f"The memory {d} is in use by process {holder}. Close that fastvg first, "
                "or pass another folder with --memory."
            ) from None
        os.ftruncate(lock_fd, 0)
        os.pwrite(lock_fd, str(os.getpid()).encode(), 0)
        try:
            if not db.exists():  # SQLite gives its -wal and -shm files the database's permissions
                os.close(os.open(db, os.O_WRONLY | os.O_CREAT, 0o600))
            conn = sqlite3.connect(str(db), timeout=30, check_same_thread=False)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
            # one transaction, the version last: a reader that finds the version finds every table (the feature
            # table too, which a read-only connection could not create)
            conn.executescript(
                f"BEGIN; {_SCHEMA} {FEATURES_SCHEMA} INSERT OR IGNORE INTO meta (key, value) "
                f"VALUES ('schema_version', '{SCHEMA_VERSION}'); COMMIT;"
            )
        except sqlite3.DatabaseError as exc:
            os.close(lock_fd)
            raise MemoryCorruptError(f"The store {db} cannot be read ({exc}).") from None
        mem = cls(d, conn, lock_fd)
        mem._make_private()
        mem.recovered = mem._recover()
        return mem

    def _make_private(self) -> None:
        """Folders 0700 and top-level files 0600 (those of older memories were world-readable).

        Images are not visited one by one: inside a 0700 folder nobody else can
        reach them, and new ones are created 0600.
        """
        d = self.directory
        for folder in (d, self.images_dir, self.images_dir / ".tmp", d / "features"):
            _tighten(folder, 0o700)
        for name in ("memory.sqlite3", "memory.sqlite3-wal", "memory.sqlite3-shm", "lock"):
            _tighten(d / name, 0o600)
        if (d / "features").is_dir():
            for p in (d / "features").iterdir():
                _tighten(p, 0o600)

    def close(self) -> None:
        """Close the database and release the lock."""
        self._conn.close()
        if self._lock_fd is not None:
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> Memory:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _writable(self) -> None:
        if self.readonly:
            raise FastvgError("This memory was opened read-only.")

    def _recover(self) -> list[str]:
        """Remove what an interrupted write left: temp files and images no row names."""
        done: list[str] = []
        tmp = self.images_dir / ".tmp"
        for p in tmp.iterdir():
            p.unlink(missing_ok=True)
            done.append(f"removed unfinished file {p.name}")
        known = {r[0] for r in self._conn.execute("SELECT image FROM examples")}
        with os.scandir(self.images_dir) as entries:  # scandir: no stat per file (10,000s of images)
            for entry in entries:
                if entry.is_file() and f"images/{entry.name}" not in known:
                    Path(entry.path).unlink(missing_ok=True)
                    done.append(f"removed image of an unfinished write {entry.name}")
        # deletes take an example's features in the same transaction, so orphans are rare: look for them
        # first (an index scan), and write (a transaction, an fsync) only when there are some
        orphan = "FROM features WHERE image_sha256 NOT IN (SELECT image_sha256 FROM examples)"
        if self._conn.execute(f"SELECT 1 {orphan} LIMIT 1").fetchone():
            self._conn.execute(f"DELETE {orphan}")
            self._conn.commit()
        return done

    # ----------------------------------------------------------------- reading
    def labels(self) -> dict[str, int]:
        """Every label with its number of examples, sorted by label.

        A writable memory keeps the counts in memory (it is the only writer), so
        the dialogue can ask on every utterance at any memory size.
        """
        if self._counts is not None:
            return dict(self._counts)
        rows = self._conn.execute("SELECT label, COUNT(*) FROM examples GROUP BY label ORDER BY label")
        counts = dict(rows)
        if not self.readonly:
            self._counts = counts
            return dict(counts)
        return counts

    def get_meta(self, key: str) -> str | None:
        """A value the agent keeps with the memory (e.g. its fitted confidence model), None when absent."""
        row = self._conn.execute("SELECT value FROM meta WHERE key=?", (key,)).fetchone()
        return None if row is None else str(row[0])

    def set_meta(self, key: str, value: str) -> None:
        """Keep a value with the memory (replacing the one under that key); a read-only memory keeps nothing."""
        if self.readonly:
            return
        with self._conn:
            self._conn.execute("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", (key, value))

    def count(self, label: str) -> int:
        """Number of examples of a label (0 when unknown)."""
        if self._counts is not None:
            return self._counts.get(label, 0)
        return int(self._conn.execute("SELECT COUNT(*) FROM examples WHERE label=?", (label,)).fetchone()[0])

    def __len__(self) -> int:
        return int(self._conn.execute("SELECT COUNT(*) FROM examples").fetchone()[0])

    def examples(self, label: str | None = None) -> list[Example]:
        """Examples in the order they were stored, of one label or all."""
        if label is None:
            rows = self._conn.execute(f"SELECT {_COLUMNS} FROM examples ORDER BY seq")
        else:
            rows = self._conn.execute(f"SELECT {_COLUMNS} FROM examples WHERE label=? ORDER BY seq", (label,))
        return [_row_to_example(r) for r in rows]

    def get(self, example_id: int) -> Example | None:
        """The example with that id, or None."""
        row = self._conn.execute(f"SELECT {_COLUMNS} FROM examples WHERE seq=?", (example_id,)).fetchone()
        return _row_to_example(row) if row else None

    def last_example(self) -> Example | None:
        """The most recently stored example, or None."""
        row = self._conn.execute(f"SELECT {_COLUMNS} FROM examples ORDER BY seq DESC LIMIT 1").fetchone()
        return _row_to_example(row) if row else None

    def image_path(self, example: Example) -> Path:
        """Absolute path of an example's PNG."""
        return self.directory / example.image

    def load_image(self, example: Example) -> np.ndarray:
        """An example's frame as RGB uint8."""
        return load_image(self.image_path(example), max_side=None)  # as stored: its hash must match

    def feature_matrix(
        self, encoder: Encoder, labels: Iterable[str] | None = None
    ) -> tuple[np.ndarray, list[str], list[int]]:
        """Features (n, dim), labels and example ids of the examples of the given labels (default all).

        Stored features are read in bulk: from the feature snapshot where it
        covers the examples, the rest in one SQLite query (then appended to the
        snapshot). Features missing for this encoder (e.g. after switching
        encoders) are computed from the stored images once and kept.
        """
        wanted = None if labels is None else set(labels)
        keys = self._conn.execute("SELECT seq, label, image_sha256 FROM examples ORDER BY seq").fetchall()
        x = self._bulk_features(encoder, keys)
        if x is not None:
            if wanted is None:
                return x, [k[1] for k in keys], [int(k[0]) for k in keys]
            mask = np.fromiter((k[1] in wanted for k in keys), dtype=bool, count=len(keys))
            return x[mask], [k[1] for k in keys if k[1] in wanted], [int(k[0]) for k in keys if k[1] in wanted]
        exs = [e for e in self.examples() if wanted is None or e.label in wanted]
        hashes = [e.image_sha256 for e in exs]
        found = self.features.get_many(feature_key(encoder), hashes)
        missing = [e for e in exs if e.image_sha256 not in found]
        if missing:
            with bar(len(missing), desc=f"encoding memory with {encoder.name}", unit="img") as pb:
                for start in range(0, len(missing), 32):
                    chunk = missing[start : start + 32]
                    feats = encoder.encode([self.load_image(e) for e in chunk])
                    new = {e.image_sha256: feats[i] for i, e in enumerate(chunk)}
                    found.update(new)
                    if not self.readonly:
                        self.features.put_many(feature_key(encoder), new)
                    pb.update(len(chunk))
        x = np.stack([found[h] for h in hashes]) if exs else np.zeros((0, encoder.dim), dtype=np.float32)
        return x, [e.label for e in exs], [e.id for e in exs]

    def _bulk_features(self, encoder: Encoder, keys: Sequence[tuple[int, str, str]]) -> np.ndarray | None:
        """Every example's stored features in one buffer, or None when some are missing.

        Rows the snapshot covers are read from it in one read; the rest come from
        one SQLite query and are appended to the snapshot (writable memories).
        """
        out = np.empty((len(keys), encoder.dim), dtype=np.float32)
        snap = _FeatureSnapshot(self.directory / "features", feature_key(encoder), encoder.dim)
        covered = snap.read_into(out, keys)
        if covered == len(keys):
            return out
        after = int(keys[covered - 1][0]) if covered else -1
        rows = self._conn.execute(
            "SELECT e.seq, f.vector FROM examples e LEFT JOIN features f "
            "ON f.encoder=? AND f.image_sha256=e.image_sha256 AND f.dim=? WHERE e.seq > ? ORDER BY e.seq",
            (feature_key(encoder), encoder.dim, after),
        ).fetchall()
        size = 4 * encoder.dim
        if len(rows) != len(keys) - covered or not all(v is not None and len(v) == size for _, v in rows):
            return None
        tail = np.frombuffer(bytearray().join(v for _, v in rows), dtype=np.float32).reshape(-1, encoder.dim)
        out[covered:] = tail
        if not self.readonly and len(keys) >= SNAPSHOT_MIN_EXAMPLES:
            try:
                snap.write(out, keys, covered)
            except OSError:
                pass  # a snapshot is only a speed-up; the database stays the truth
        return out

    # ----------------------------------------------------------------- writing
    def add(
        self, frame: np.ndarray, label: str, source: str = "camera", features: dict[str, np.ndarray] | None = None
    ) -> Example:
        """Store a frame under a label (normalised here), with its features per encoder name.

        Returns the stored example once it is durable: image fsynced and renamed, row committed.
        """
        self._writable()
        label, frame, digest = _prepared(frame, label)
        uid = uuid.uuid4().hex
        rel = f"images/{uid}.png"
        tmp = self.images_dir / ".tmp" / f"{uid}.png"
        data = encode_png(frame)
        source = clean_text(source)
        with open(tmp, "wb", opener=_private_file) as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.directory / rel)
        _fsync_dir(self.images_dir)
        try:
            with self._conn:
                cur = self._conn.execute(
                    "INSERT INTO examples (uid, label, image, image_sha256, width, height, created, source) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                    (uid, label, rel, digest, frame.shape[1], frame.shape[0], time.time(), source),
                )
                if features:
                    for enc, vec in features.items():
                        self.features.put_many(enc, {digest: vec}, commit=False)
        except BaseException:
            (self.directory / rel).unlink(missing_ok=True)
            raise
        self._counted([label], +1)
        return Example(_rowid(cur), uid, label, rel, digest, frame.shape[1], frame.shape[0], time.time(), source)

    def add_many(
        self,
        items: Sequence[tuple[np.ndarray, str, str]],
        features: Sequence[dict[str, np.ndarray] | None] | None = None,
    ) -> list[Example]:
        """Store many (frame, label, source) at once, with the guarantees of :meth:`add` and one disk sync.

        Every PNG is written under images/.tmp, the whole batch is flushed to
        disk once (instead of one fsync per file), renamed into images/ and the
        folder fsynced; only then do all rows commit, in one transaction.
        features: per item, its features per encoder name (or None).
        """
        self._writable()
        if features is not None and len(features) != len(items):
            raise ValueError(f"{len(items)} items but {len(features)} feature entries")
        planned: list[tuple[str, str, str, np.ndarray, str]] = []
        try:
            for frame, label, source in items:
                label, frame, digest = _prepared(frame, label)
                uid = uuid.uuid4().hex
                with open(self.images_dir / ".tmp" / f"{uid}.png", "wb", opener=_private_file) as f:
                    f.write(encode_png(frame))
                planned.append((uid, label, digest, frame, clean_text(source)))
            os.sync()
            for uid, *_ in planned:
                os.replace(self.images_dir / ".tmp" / f"{uid}.png", self.images_dir / f"{uid}.png")
            _fsync_dir(self.images_dir)
            created = time.time()
            out: list[Example] = []
            with self._conn:
                for i, (uid, label, digest, frame, source) in enumerate(planned):
                    rel = f"images/{uid}.png"
                    cur = self._conn.execute(
                        "INSERT INTO examples (uid, label, image, image_sha256, width, height, created, source) "
                        "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                        (uid, label, rel, digest, frame.shape[1], frame.shape[0], created, source),
                    )
                    for enc, vec in ((features[i] or {}) if features is not None else {}).items():
                        self.features.put_many(enc, {digest: vec}, commit=False)
                    out.append(
                        Example(_rowid(cur), uid, label, rel, digest, frame.shape[1], frame.shape[0], created, source)
                    )
        except BaseException:
            for uid, *_ in planned:
                (self.images_dir / ".tmp" / f"{uid}.png").unlink(missing_ok=True)
                (self.images_dir / f"{uid}.png").unlink(missing_ok=True)
            raise
        self._counted([e.label for e in out], +1)
        return out

    def _counted(self, labels: Sequence[str], step: int) -> None:
        """Keep the cached label counts in step with a committed write (step +1 per added, -1 per removed)."""
        if self._counts is None:
            return
        counts = self._counts
        new_label = False
        for label in labels:
            n = counts.get(label, 0) + step
            if n > 0:
                new_label = new_label or label not in counts
                counts[label] = n
            else:
                counts.pop(label, None)
        if new_label:
            self._counts = dict(sorted(counts.items()))

    def _delete(self, examples: Sequence[Example]) -> None:
        if not examples:
            return
        with self._conn:
            self._conn.executemany("DELETE FROM examples WHERE seq=?", [(e.id,) for e in examples])
            self._conn.executemany(
                "DELETE FROM features WHERE image_sha256=? AND NOT EXISTS "
                "(SELECT 1 FROM examples WHERE examples.image_sha256=features.image_sha256)",
                [(e.image_sha256,) for e in examples],
            )
        self._counted([e.label for e in examples], -1)
        for e in examples:
            (self.directory / e.image).unlink(missing_ok=True)

    def remove(self, example_id: int) -> Example:
        """Delete one example (row, features no other example shares, image file)."""
        self._writable()
        ex = self.get(example_id)
        if ex is None:
            raise FastvgError(f"There is no example {example_id}; `fastvg memory list --examples` shows the ids.")
        self._delete([ex])
        return ex

    def forget(self, label: str) -> int:
        """Delete every example of a label; returns how many there were."""
        self._writable()
        exs = self.examples(normalise_label(label))
        self._delete(exs)
        return len(exs)

    def forget_all(self) -> int:
        """Delete every example; returns how many there were."""
        self._writable()
        exs = self.examples()
        self._delete(exs)
        return len(exs)

    def rename(self, old: str, new: str) -> int:
        """Give a label's examples a new label (merging into it if it exists); returns how many moved."""
        self._writable()
        old_n, new_n = normalise_label(old), normalise_label(new)
        with self._conn:
            cur = self._conn.execute("UPDATE examples SET label=? WHERE label=?", (new_n, old_n))
        self._counts = None
        if cur.rowcount == 0:
            raise FastvgError(f"There is no label {old_n!r}; `fastvg memory list` shows the labels.")
        return cur.rowcount

    # ------------------------------------------------------- ImageFolder trees
    def import_folder(
        self,
        root: str | Path,
        per_label: int | None = None,
        encoder: Encoder | None = None,
        source_prefix: str = "import",
        more: Callable[[Sequence[str]], MoreFeatures] | None = None,
    ) -> ImportReport:
        """Add the images of an ImageFolder tree (``<label>/<image>``), the first per_label of each label.

        The tree is read by :func:`~fastvg.memory.imagefolder.scan_imagefolder`
        (DatasetError when it has no usable label folder, or two folders are one
        label); what it left out is in the report's ``left_out``, unreadable
        images in ``refused``. Images already stored under the same label are
        skipped, so an import can be repeated. With an encoder, features are computed in batches and
        stored with the rows. more: given the labels planned (one per image, in
        order), the function of import_frames' ``more`` (the agent's region views).
        """
        self._writable()
        tree = scan_imagefolder(root)
        root = tree.root
        plan: list[tuple[str, Path]] = []
        refused: list[str] = []
        for folder, files in tree.images.items():
            plan.extend((tree.labels[folder], p) for p in (files[:per_label] if per_label else files))

        def decoded() -> Iterable[tuple[str, np.ndarray, str]]:
            for label, path in plan:
                try:  # decoded no larger than it is stored: a large JPEG at reduced scale
                    yield label, load_image(path, max_side=MAX_STORED_SIDE), f"{source_prefix}:{path}"
                except InvalidImageError as exc:
                    refused.append(str(exc))

        added, skipped = self.import_frames(
            decoded(),
            encoder,
            total=len(plan),
            desc=f"importing {root.name}",
            more=more([label for label, _ in plan]) if more is not None else None,
        )
        return ImportReport(added, skipped, refused, self.labels(), tree.left_out)

    def import_frames(
        self,
        items: Iterable[tuple[str, np.ndarray, str]],
        encoder: Encoder | None = None,
        total: int | None = None,
        desc: str = "importing",
        *,
        batch_size: int = 32,
        more: MoreFeatures | None = None,
    ) -> tuple[int, int]:
        """Add (label, frame, source) items in batches of batch_size (one disk sync and, with an encoder,
        one encoder call per batch), skipping frames already stored under the same label.

        items may decode as they go (a generator over files or zip members):
        each frame is validated and shrunk to its stored size as soon as it is
        taken, so at most one frame as given and one batch of stored-size frames
        are held at once, whatever the number of items.
        more: called on each batch's frames and labels (in store order) for more
        features to store with each row, per encoder name (the agent's region views).
        Returns (added, skipped as duplicates). Used by every bulk import (folders, zip archives).
        """
        self._writable()
        have = {(lbl, h) for lbl, h in self._conn.execute("SELECT label, image_sha256 FROM examples")}
        added = skipped = 0
        batch: list[tuple[np.ndarray, str, str]] = []
        with bar(total or 0, desc=desc, unit="img") as pb:

            def flush() -> None:
                nonlocal added
                if batch:
                    frames, labels = [f for f, _, _ in batch], [lbl for _, lbl, _ in batch]
                    vecs: list[dict[str, np.ndarray]] = [{} for _ in batch]
                    if encoder is not None:
                        for vec, f in zip(vecs, encoder.encode(frames)):
                            vec[feature_key(encoder)] = f
                    if more is not None:
                        for vec, extra in zip(vecs, more(frames, labels)):
                            vec.update(extra)
                    self.add_many(batch, vecs)  # prepares each again: a hash, no resize (cheap)
                    added += len(batch)
                    pb.update(len(batch))
                    batch.clear()

            for label, frame, source in items:
                label, frame, digest = _prepared(frame, label)  # the frame as given is let go here
                key = (label, digest)
                if key in have:
                    skipped += 1
                    pb.update(1)
                    continue
                have.add(key)
                batch.append((frame, label, source))
                if len(batch) >= batch_size:
                    flush()
            flush()
        return added, skipped

    def export_folder(self, out: str | Path) -> int:
        """Write every example to ``out/<label>/<id>.png`` plus ``out/manifest.json``; returns the count.

        out must not exist or be empty, so nothing of the user's is overwritten.
        """
        out = Path(out).expanduser()
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            raise FastvgError(f"{out} exists and is not an empty folder; export needs a new or empty folder.")
        out.mkdir(parents=True, exist_ok=True)
        manifest = []
        exs = self.examples()
        for e in exs:
            (out / e.label).mkdir(exist_ok=True)
            name = f"{e.label}/{e.id:06d}.png"
            shutil.copyfile(self.image_path(e), out / name)
            manifest.append({"file": name, **e.as_dict()})
        (out / "manifest.json").write_text(
            json.dumps({"fastvg_memory": SCHEMA_VERSION, "examples": manifest}, indent=1)
        )
        return len(exs)

    # ----------------------------------------------------------------- checking
    def check(self, encoder: Encoder | None = None, tolerance: float = 1e-3) -> CheckReport:
        """Verify that files, rows and features agree (see _check), reading rows and features in one snapshot,
        so that another process committing meanwhile cannot make them seem to disagree."""
        begun = not self._conn.in_transaction
        if begun:
            self._conn.execute("BEGIN")
        try:
            rep, missing = self._check(encoder, tolerance)
        finally:
            if begun:
                self._conn.rollback()
        if self.readonly and missing and begun:
            # a writer may have deleted an example after the snapshot was read: its image is then gone
            # with its row, which is not damage; look again, outside the snapshot
            gone = {
                eid
                for eid, _ in missing
                if self._conn.execute("SELECT 1 FROM examples WHERE seq=?", (eid,)).fetchone() is None
            }
            for eid, msg in missing:
                if eid in gone:
                    rep.problems.remove(msg)
                    rep.in_flight.append(f"{msg}; its example was removed while checking")
        return rep

    def _check(self, encoder: Encoder | None, tolerance: float) -> tuple[CheckReport, list[tuple[int, str]]]:
        """Verify that files, rows and features agree; also returns (example id, problem) of missing images.

        Every row's image must exist, decode, and hash to the stored sha256;
        every encoder with features must have them for every example, finite and
        of one size; no image file may lack a row (except writes in flight while
        another process holds the memory). With an encoder, each example's stored
        features are also recomputed and compared.
        """
        rep = CheckReport(recovered=list(self.recovered))
        exs = self.examples()
        rep.examples = len(exs)
        rep.labels = len({e.label for e in exs})
        missing: list[tuple[int, str]] = []
        for e in exs:
            path = self.image_path(e)
            if not path.is_file():
                missing.append((e.id, f"example {e.id} ({e.label}): image {e.image} is missing"))
                rep.problems.append(missing[-1][1])
                continue
            try:
                frame = load_image(path, max_side=None)
            except InvalidImageError as exc:
                rep.problems.append(f"example {e.id} ({e.label}): {exc}")
                continue
            if image_hash(frame) != e.image_sha256:
                rep.problems.append(f"example {e.id} ({e.label}): image {e.image} does not match its checksum")
        hashes = {e.image_sha256 for e in exs}
        for (enc,) in self._conn.execute("SELECT DISTINCT encoder FROM features").fetchall():
            stored = self.features.get_many(enc, sorted(hashes))
            rows = self._conn.execute(
                "SELECT COUNT(*), COUNT(DISTINCT dim) FROM features WHERE encoder=?", (enc,)
            ).fetchone()
            rep.encoders[enc] = len(stored)
            if rows[1] > 1:
                rep.problems.append(f"features of {enc} have {rows[1]} different sizes")
            lacking = hashes - set(stored)
            if lacking:  # not damage: they are computed from the images when that encoder is next used
                rep.notes.append(f"{len(lacking)} examples have no {enc} features yet")
            orphans = rows[0] - len(stored)
            if orphans:
                rep.problems.append(f"{orphans} {enc} feature rows belong to no example")
            bad = [h for h, v in stored.items() if not np.all(np.isfinite(v))]
            if bad:
                rep.problems.append(f"{len(bad)} {enc} feature vectors are not finite")
        if encoder is not None and exs:
            stored = self.features.get_many(feature_key(encoder), sorted(hashes))
            for start in range(0, len(exs), 32):
                chunk = [
                    e for e in exs[start : start + 32] if e.image_sha256 in stored and self.image_path(e).is_file()
                ]
                if not chunk:
                    continue
                fresh = encoder.encode([self.load_image(e) for e in chunk])
                for i, e in enumerate(chunk):
                    if float(np.max(np.abs(fresh[i] - stored[e.image_sha256]))) > tolerance:
                        rep.problems.append(
                            f"example {e.id} ({e.label}): stored {encoder.name} features differ from its image's"
                        )
        named = {e.image for e in exs}
        if self.images_dir.is_dir():
            for p in self.images_dir.iterdir():
                if p.is_file() and f"images/{p.name}" not in named:
                    msg = f"image {p.name} belongs to no example"
                    (rep.in_flight if self.readonly else rep.problems).append(msg)
        return rep, missing


class _FeatureSnapshot:
    """The feature matrix of one encoder as raw float32 rows in store order, plus what they cover.

    ``<enc>.json`` holds the number of rows, their size and a digest of the
    (seq, image hash) of the examples they belong to. Rows are only trusted for
    the examples whose keys still hash to that digest, so a deleted, replaced or
    reordered example makes the snapshot be rewritten, never misread. New rows
    are appended (data fsynced before the .json that covers them is renamed
    into place); a rewrite goes through a temporary file and a rename.
    """

    def __init__(self, folder: Path, encoder_name: str, dim: int) -> None:
        self.folder = folder
        self.data = folder / f"{encoder_name}.f32"
        self.meta = folder / f"{encoder_name}.json"
        self.dim = dim

    @staticmethod
    def digest(keys: Sequence[tuple[int, str, str]]) -> str:
        h = hashlib.sha256()
        h.update("".join(f"{k[0]}:{k[2]}\n" for k in keys).encode())
        return h.hexdigest()

    def read_into(self, out: np.ndarray, keys: Sequence[tuple[int, str, str]]) -> int:
        """Fill out's first rows from the snapshot; returns how many rows it covered (0 when unusable)."""
        try:
            meta = json.loads(self.meta.read_text(encoding="utf-8"))
            rows, dim = int(meta["rows"]), int(meta["dim"])
        except (OSError, ValueError, KeyError, TypeError, RecursionError):
            return 0
        if dim != self.dim or not 0 < rows <= len(keys) or meta.get("digest") != self.digest(keys[:rows]):
            return 0
        try:
            with open(self.data, "rb") as f:
                got = f.readinto(out[:rows].data.cast("B"))
        except OSError:
            return 0
        return rows if got == rows * dim * 4 else 0

    def write(self, x: np.ndarray, keys: Sequence[tuple[int, str, str]], covered: int) -> None:
        """Make the snapshot cover every row of x: append the new rows, or rewrite it when covered is 0."""
        self.folder.mkdir(mode=0o700, exist_ok=True)
        size = 4 * self.dim
        if covered:
            with open(self.data, "r+b") as f:
                f.truncate(covered * size)
                f.seek(covered * size)
                f.write(np.ascontiguousarray(x[covered:]).data.cast("B"))
                f.flush()
                os.fsync(f.fileno())
        else:
            tmp = self.folder / f".{self.data.name}.{uuid.uuid4().hex}.tmp"
            with open(tmp, "wb", opener=_private_file) as f:
                f.write(np.ascontiguousarray(x).data.cast("B"))
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.data)
        meta = {"rows": len(keys), "dim": self.dim, "digest": self.digest(keys)}
        tmp = self.folder / f".{self.meta.name}.{uuid.uuid4().hex}.tmp"
        with open(tmp, "w", encoding="utf-8", opener=_private_file) as f:
            f.write(json.dumps(meta))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.meta)
        _fsync_dir(self.folder)
