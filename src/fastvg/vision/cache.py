"""Features cached by (encoder name, image content hash): every image is encoded once.

The cache is one SQLite table. The memory store keeps its examples' features in
the same table of its own database; data sets (evaluate, experiments) use a
cache file in the per-user cache directory.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fastvg.errors import InvalidImageError
from fastvg.progress import bar
from fastvg.vision.encoders import Encoder, feature_key
from fastvg.vision.preprocess import image_hash, load_image

SCHEMA = """
CREATE TABLE IF NOT EXISTS features (
    encoder TEXT NOT NULL,
    image_sha256 TEXT NOT NULL,
    dim INTEGER NOT NULL,
    vector BLOB NOT NULL,
    PRIMARY KEY (encoder, image_sha256)
) WITHOUT ROWID;
"""


class FeatureCache:
    """Feature vectors keyed by encoder name and image hash, in a SQLite database.

    Pass a path to own a database file, or an open connection to share one
    (the memory store does, so an example and its features commit together).
    """

    def __init__(self, db: str | Path | sqlite3.Connection) -> None:
        if isinstance(db, sqlite3.Connection):
            self._conn = db
            self._owns = False
        else:
            Path(db).parent.mkdir(parents=True, exist_ok=True)
            self._conn = sqlite3.connect(str(db), timeout=30, check_same_thread=False)
            self._conn.execute("PRAGMA journal_mode=WAL")
            self._owns = True
        self._lock = threading.RLock()
        with self._lock:
            self._conn.executescript(SCHEMA)

    def get_many(self, encoder: str, hashes: Sequence[str]) -> dict[str, np.ndarray]:
        """Cached vectors of those hashes that have one."""
        found: dict[str, np.ndarray] = {}
        with self._lock:
            for start in range(0, len(hashes), 500):
                chunk = list(hashes[start : start + 500])
                marks = ",".join("?" * len(chunk))
                rows = self._conn.execute(
                    f"SELECT image_sha256, dim, vector FROM features WHERE encoder=? AND image_sha256 IN ({marks})",
                    [encoder, *chunk],
                ).fetchall()
                for h, dim, blob in rows:
                    vec = np.frombuffer(blob, dtype=np.float32)
                    if vec.shape[0] == dim:
                        found[h] = vec
        return found

    def put_many(self, encoder: str, items: dict[str, np.ndarray], commit: bool = True) -> None:
        """Store vectors (float32) under (encoder, hash); existing ones are replaced."""
        rows = [
            (encoder, h, int(v.shape[0]), np.ascontiguousarray(v, dtype=np.float32).tobytes()) for h, v in items.items()
        ]
        with self._lock:
            self._conn.executemany(
                "INSERT OR REPLACE INTO features (encoder, image_sha256, dim, vector) VALUES (?, ?, ?, ?)", rows
            )
            if commit:
                self._conn.commit()

    def close(self) -> None:
        """Close the database if this cache opened it."""
        if self._owns:
            self._conn.close()


def encode_frames(
    encoder: Encoder,
    frames: Sequence[np.ndarray],
    cache: FeatureCache | None = None,
    hashes: Sequence[str] | None = None,
    desc: str = "encoding",
    batch_size: int = 32,
) -> np.ndarray:
    """Features (n, dim) of frames, taking cached ones and encoding (in batches) and caching the rest."""
    hashes = list(hashes) if hashes is not None else [image_hash(f) for f in frames]
    out = np.empty((len(frames), encoder.dim), dtype=np.float32)
    cached = cache.get_many(feature_key(encoder), hashes) if cache is not None else {}
    missing = [i for i, h in enumerate(hashes) if h not in cached]
    for i, h in enumerate(hashes):
        if h in cached:
            out[i] = cached[h]
    if missing:
        with bar(len(missing), desc=desc, unit="img") as pb:
            for start in range(0, len(missing), batch_size):
                idx = missing[start : start + batch_size]
                feats = encoder.encode([frames[i] for i in idx])
                out[idx] = feats
                if cache is not None:
                    cache.put_many(feature_key(encoder), {hashes[i]: feats[j] for j, i in enumerate(idx)})
                pb.update(len(idx))
    return out


def encode_files(
    encoder: Encoder,
    paths: Sequence[Path],
    cache: FeatureCache | None = None,
    desc: str = "encoding",
    batch_size: int = 32,
    unusable: list[tuple[Path, str]] | None = None,
) -> np.ndarray:
    """Features (n, dim) of image files; files whose pixels were seen before are not re-encoded.

    Files are decoded one batch at a time, so a large folder never sits in memory whole.
    unusable: None raises InvalidImageError on the first file that cannot be used
    (undecodable, too small, too large); a list collects (path, reason) of each
    such file instead and leaves it out, so the result has one row per usable file,
    in order.
    """
    out = np.empty((len(paths), encoder.dim), dtype=np.float32)
    kept = 0
    with bar(len(paths), desc=desc, unit="img") as pb:
        for start in range(0, len(paths), batch_size):
            frames = []
            for p in paths[start : start + batch_size]:
                try:
                    frames.append(load_image(p))
                except InvalidImageError as exc:
                    if unusable is None:
                        raise
                    unusable.append((Path(p), str(exc)))
            hashes = [image_hash(f) for f in frames]
            cached = cache.get_many(feature_key(encoder), hashes) if cache is not None else {}
            todo = [j for j, h in enumerate(hashes) if h not in cached]
            if todo:
                feats = encoder.encode([frames[j] for j in todo])
                for k, j in enumerate(todo):
                    cached[hashes[j]] = feats[k]
                if cache is not None:
                    cache.put_many(feature_key(encoder), {hashes[j]: feats[k] for k, j in enumerate(todo)})
            for h in hashes:
                out[kept] = cached[h]
                kept += 1
            pb.update(min(batch_size, len(paths) - start))
    return out[:kept]
