"""Data sets as features: any ImageFolder tree (``<label>/<image>``), SOTA included.

    from fastvg.experiments.datasets import load_imagefolder
    data = load_imagefolder("../shared/datasets/sota", "efficientnet-lite0")
    data.features        # {"apple": (20, 1280) array, ...}, images in natural order
    data.paths           # {"apple": [Path(...apple0.png), ...]}

Features are cached on disk by (encoder name, image content hash), as in the
memory, in ``features.sqlite3`` of :func:`fastvg.config.default_cache_dir`, so
a folder is encoded once; only new or changed images are encoded again.
Exact duplicate images within a label (SOTA's cup14.png and cup18.png are one
picture) are kept once, so a query can never be a copy of a support image.
SOTA (Small Objects daTAset) is by José Miguel Cano Santín (2019), CC BY 4.0.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fastvg.config import DEFAULT_ENCODER, default_cache_dir
from fastvg.errors import DatasetError, InvalidImageError
from fastvg.memory.imagefolder import scan_imagefolder
from fastvg.vision.cache import FeatureCache, encode_files
from fastvg.vision.encoders import Encoder, load_encoder
from fastvg.vision.preprocess import load_image

#: The cache file of data-set features inside the cache directory.
CACHE_FILE = "features.sqlite3"


@dataclass
class FolderFeatures:
    """Features of an ImageFolder tree.

    features: label -> (n_images, dim) float32; paths: label -> image files (same order);
    encoder: the encoder's name; encode_ms_per_image: measured milliseconds to
    encode one image (None unless measured); duplicates: files left out because
    they repeat an earlier image of the same label; unusable: (file, reason) of
    images left out because they cannot be used (undecodable, under 16 x 16, ...);
    left_out: (folder or file, reason) of what the tree's scan did not take
    (:attr:`fastvg.memory.imagefolder.ImageFolderTree.left_out`).
    """

    root: Path
    encoder: str
    features: dict[str, np.ndarray]
    paths: dict[str, list[Path]]
    encode_ms_per_image: float | None = None
    duplicates: list[Path] = field(default_factory=list)
    unusable: list[tuple[Path, str]] = field(default_factory=list)
    left_out: list[tuple[str, str]] = field(default_factory=list)

    @property
    def labels(self) -> list[str]:
        """The labels, sorted."""
        return sorted(self.features)

    def subset(self, labels: Sequence[str]) -> FolderFeatures:
        """The same data set restricted to some labels."""
        missing = [lbl for lbl in labels if lbl not in self.features]
        if missing:
            raise DatasetError(f"{self.root} has no label(s) {', '.join(missing)}; it has: {', '.join(self.labels)}.")
        return FolderFeatures(
            self.root,
            self.encoder,
            {k: self.features[k] for k in labels},
            {k: self.paths[k] for k in labels},
            self.encode_ms_per_image,
            [p for p in self.duplicates if p.parent.name in labels],
            [(p, r) for p, r in self.unusable if p.parent.name in labels],
            self.left_out,
        )


def imagefolder_paths(root: str | Path) -> dict[str, list[Path]]:
    """label folder -> image files of an ImageFolder tree (natural order), read by scan_imagefolder
    (DatasetError when it has no label folders, or two of them are one label)."""
    return scan_imagefolder(root).images


def load_usable(path: Path, unusable: list[tuple[Path, str]]) -> np.ndarray | None:
    """The image at path, or None (and (path, reason) appended to unusable) when it cannot be read.

    A photo set may hold a damaged or foreign file among its images; the commands
    that replay a set (simulate, evaluate-scenes) leave such files out, as
    load_imagefolder does, and say so once.
    """
    try:
        return load_image(path)
    except InvalidImageError as exc:
        unusable.append((path, str(exc)))
        return None


def measure_encode_ms(encoder: Encoder, paths: Sequence[Path], n: int = 8) -> float:
    """Milliseconds per image to encode (decoding included) a batch of up to n of the files, uncached."""
    chosen = list(paths)[:n]
    if not chosen:
        return 0.0
    t0 = time.perf_counter()
    encoder.encode([load_image(p) for p in chosen])
    return 1000.0 * (time.perf_counter() - t0) / len(chosen)


def load_imagefolder(
    root: str | Path,
    encoder: str | Encoder = DEFAULT_ENCODER,
    cache_dir: str | Path | None = None,
    labels: Sequence[str] | None = None,
    measure_encode: bool = False,
) -> FolderFeatures:
    """Features of every image of an ImageFolder tree (or of some labels), cached on disk.

    Images that cannot be used (undecodable, too small, too large) are left out
    and listed in ``unusable``; a label left with none is dropped.
    measure_encode: also time the encoder on a few of the images, uncached
    (fills encode_ms_per_image even when every feature came from the cache).
    """
    scan = scan_imagefolder(root)
    root, tree = scan.root, dict(scan.images)
    if labels is not None:
        unknown = [lbl for lbl in labels if lbl not in tree]
        if unknown:
            raise DatasetError(f"{root} has no label(s) {', '.join(unknown)}; it has: {', '.join(sorted(tree))}.")
        tree = {lbl: tree[lbl] for lbl in labels}
    enc = load_encoder(encoder) if isinstance(encoder, str) else encoder
    cache = FeatureCache(Path(cache_dir).expanduser() / CACHE_FILE if cache_dir else default_cache_dir() / CACHE_FILE)
    try:
        flat = [p for lbl in sorted(tree) for p in tree[lbl]]
        unusable: list[tuple[Path, str]] = []
        feats = encode_files(enc, flat, cache, desc=f"encoding {root.name}", unusable=unusable)
    finally:
        cache.close()
    if unusable:
        bad = {p for p, _ in unusable}
        tree = {lbl: kept for lbl, files in tree.items() if (kept := [p for p in files if p not in bad])}
        flat = [p for p in flat if p not in bad]
        if not tree:
            raise DatasetError(f"No usable image in {root}: {unusable[0][1]}")
    out: dict[str, np.ndarray] = {}
    paths: dict[str, list[Path]] = {}
    duplicates: list[Path] = []
    start = 0
    for lbl in sorted(tree):
        rows = feats[start : start + len(tree[lbl])]
        start += len(tree[lbl])
        seen: set[bytes] = set()
        keep = []
        for j, row in enumerate(rows):
            key = row.tobytes()
            if key in seen:
                duplicates.append(tree[lbl][j])
                continue
            seen.add(key)
            keep.append(j)
        out[lbl] = rows[keep]
        paths[lbl] = [tree[lbl][j] for j in keep]
    ms = measure_encode_ms(enc, flat) if measure_encode else None
    return FolderFeatures(root, enc.name, out, paths, ms, duplicates, unusable, scan.left_out)
