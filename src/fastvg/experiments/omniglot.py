"""Omniglot (Lake et al. 2015) for Experiment 1: loaders and the Conv-4 encoder trained on its background split.

Two layouts are read:

- the numpy archives ``images_background.npz`` / ``images_evaluation.npz``
  (``images``: bool (characters, 20, 105, 105), True = paper; ``labels``), as
  repacked by bitsandscraps/omniglot;
- the official release zips ``images_background.zip`` / ``images_evaluation.zip``
  (and the reduced ``images_background_small1/2.zip``), laid out as
  ``<split>/<Alphabet>/characterNN/<id>_<drawer>.png``, or the same tree unpacked.

Every character becomes a (drawers, 28, 28) uint8 array (ink dark, paper 255),
the thesis's input size. Omniglot: MIT licence, copyright 2015 Brenden Lake.
"""

from __future__ import annotations

import io
import json
import logging
import re
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
from PIL import Image

from fastvg.errors import DatasetError, FastvgError
from fastvg.vision import conv4
from fastvg.vision.conv4 import Conv4Encoder, TrainReport

log = logging.getLogger(__name__)

#: Side of the images the thesis fed its Conv-4 (SPEC Experiment 1).
OMNIGLOT_SIZE = 28
#: Where the public originals are.
OMNIGLOT_URL = "https://github.com/brendenlake/omniglot/tree/master/python"
SPLITS = ("background", "evaluation")

_PNG_NAME = re.compile(r"^(?:.*/)?(?P<alphabet>[^/]+)/(?P<character>character\d+)/(?P<id>\d+)_(?P<drawer>\d+)\.png$")


@dataclass
class OmniglotSet:
    """The characters of one split: images (characters, drawers, size, size) uint8, ink dark.

    names: "<Alphabet>/characterNN" where the alphabet is known, else "character<id>";
    char_ids: Omniglot character ids (background 1..964, evaluation 965..1623).
    """

    split: str
    images: np.ndarray
    names: list[str]
    char_ids: np.ndarray

    def __len__(self) -> int:
        return int(self.images.shape[0])

    @property
    def alphabets(self) -> list[str]:
        """The alphabet of each character ("" where unknown)."""
        return [n.split("/")[0] if "/" in n else "" for n in self.names]


def resize_characters(paper: np.ndarray, size: int) -> np.ndarray:
    """Character images (..., h, w), bool (True = paper) or uint8, resized to (..., size, size) uint8.

    Area interpolation (OpenCV INTER_AREA: each output pixel the mean of the
    input pixels it covers), the same for both layouts.
    """
    import cv2

    lead = paper.shape[:-2]
    flat = paper.reshape(-1, *paper.shape[-2:])
    out = np.empty((flat.shape[0], size, size), dtype=np.uint8)
    for i, img in enumerate(flat):
        img = img.astype(np.uint8) * 255 if img.dtype == bool else img
        out[i] = img if img.shape == (size, size) else cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    return out.reshape(*lead, size, size)


def load_omniglot_npz(
    path: str | Path, size: int = OMNIGLOT_SIZE, alphabets_json: str | Path | None = None, limit: int | None = None
) -> OmniglotSet:
    """Read images_<split>.npz (its first `limit` characters if given); names from evaluation_alphabets.json."""
    p = Path(path)
    if not p.is_file():
        raise DatasetError(
            f"No Omniglot archive at {p}; see {OMNIGLOT_URL} or point --data at a folder "
            "holding images_background/evaluation (.npz or .zip)."
        )
    split = "evaluation" if "evaluation" in p.name else "background"
    with np.load(p) as data:
        if "images" not in data.files:
            raise DatasetError(f"{p} has no 'images' array; expected the bitsandscraps/omniglot layout.")
        raw = data["images"][:limit]
    if raw.ndim != 4:
        raise DatasetError(f"{p}: images must be (characters, drawers, h, w), got shape {raw.shape}.")
    images = resize_characters(raw, size)
    first = 965 if split == "evaluation" else 1
    char_ids = np.arange(first, first + raw.shape[0])
    names = [f"character{i}" for i in char_ids]
    meta = Path(alphabets_json) if alphabets_json else p.with_name("evaluation_alphabets.json")
    if split == "evaluation" and meta.is_file():
        by_id = {
            int(e["char_id"]): f"{e['alphabet']}/character{int(e['character']):02d}"
            for e in json.loads(meta.read_text())
        }
        names = [by_id.get(int(i), n) for i, n in zip(char_ids, names)]
    return OmniglotSet(split=split, images=images, names=names, char_ids=char_ids)


def load_omniglot_zip(path: str | Path, size: int = OMNIGLOT_SIZE) -> OmniglotSet:
    """Read an official release zip (or its unpacked folder): <split>/<Alphabet>/characterNN/<id>_<drawer>.png."""
    p = Path(path)
    files: dict[tuple[str, str], list[tuple[int, int, str]]] = {}
    if p.is_dir():
        members = [str(f.relative_to(p)) for f in p.rglob("*.png")]
    elif zipfile.is_zipfile(p):
        with zipfile.ZipFile(p) as z:
            members = z.namelist()
    else:
        raise DatasetError(
            f"{p} is neither an Omniglot zip nor a folder; expected the official release layout "
            f"<split>/<Alphabet>/characterNN/<id>_<drawer>.png (see {OMNIGLOT_URL})."
        )
    for name in members:
        m = _PNG_NAME.match(name.replace("\\", "/"))
        if m:
            key = (m["alphabet"], m["character"])
            files.setdefault(key, []).append((int(m["drawer"]), int(m["id"]), name))
    if not files:
        raise DatasetError(f"{p} holds no <Alphabet>/characterNN/<id>_<drawer>.png files.")
    drawers = {len(v) for v in files.values()}
    if len(drawers) != 1:
        raise DatasetError(f"{p}: characters have different numbers of drawers ({sorted(drawers)}).")
    keys = sorted(files)
    n_drawers = drawers.pop()
    raw: np.ndarray | None = None
    char_ids = np.empty(len(keys), dtype=np.int64)
    reader = zipfile.ZipFile(p) if not p.is_dir() else None
    try:
        for c, key in enumerate(keys):
            entries = sorted(files[key])
            char_ids[c] = entries[0][1]
            for d, (_drawer, _id, name) in enumerate(entries):
                data = reader.read(name) if reader else (p / name).read_bytes()
                with Image.open(io.BytesIO(data)) as img:
                    pixels = np.asarray(img.convert("L"), dtype=np.uint8)
                if raw is None:
                    raw = np.empty((len(keys), n_drawers, *pixels.shape), dtype=np.uint8)
                raw[c, d] = pixels
    finally:
        if reader:
            reader.close()
    assert raw is not None  # files is not empty, so at least one image was read
    images = resize_characters(raw, size)
    split = "evaluation" if "evaluation" in p.name else "background"
    return OmniglotSet(split=split, images=images, names=[f"{a}/{c}" for a, c in keys], char_ids=char_ids)


def load_omniglot(source: str | Path, split: str, size: int = OMNIGLOT_SIZE, limit: int | None = None) -> OmniglotSet:
    """One split from a folder holding images_<split>.npz, images_<split>.zip or images_<split>/, or a file.

    limit: keep only the first `limit` characters (reduced runs).
    """
    if split not in SPLITS:
        raise DatasetError(f"Unknown Omniglot split {split!r}; use one of {SPLITS}.")
    p = Path(source)
    if p.is_file():
        if p.suffix == ".npz":
            return load_omniglot_npz(p, size, limit=limit)
        return _limit(load_omniglot_zip(p, size), limit)
    for candidate in (p / f"images_{split}.npz", p / f"images_{split}.zip", p / f"images_{split}"):
        if candidate.exists():
            if candidate.suffix == ".npz":
                return load_omniglot_npz(candidate, size, limit=limit)
            return _limit(load_omniglot_zip(candidate, size), limit)
    raise DatasetError(
        f"No Omniglot {split} split in {p}: expected images_{split}.npz or images_{split}.zip "
        f"(download the zips from {OMNIGLOT_URL})."
    )


def _limit(chars: OmniglotSet, limit: int | None) -> OmniglotSet:
    if limit is None:
        return chars
    return OmniglotSet(chars.split, chars.images[:limit], chars.names[:limit], chars.char_ids[:limit])


def _rotation_classes(images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every character rotated by 0/90/180/270 degrees as its own class (Vinyals et al., Santoro et al.).

    images: (characters, drawers, s, s) -> ((4 * characters * drawers, s, s), class per image).
    """
    chars, drawers = images.shape[:2]
    rotated = [np.rot90(images, k, axes=(2, 3)) for k in range(4)]
    stacked = np.concatenate(rotated, axis=0).reshape(-1, images.shape[2], images.shape[3])
    labels = np.repeat(np.arange(4 * chars), drawers)
    return np.ascontiguousarray(stacked), labels


def _shift_augment(batch: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random translations of up to 2 pixels (paper-valued padding), one per image."""
    out = np.empty_like(batch)
    pad = 2
    fill = float(batch.max())
    padded = np.pad(batch, ((0, 0), (0, 0), (pad, pad), (pad, pad)), constant_values=fill)
    offsets = rng.integers(0, 2 * pad + 1, size=(len(batch), 2))
    s = batch.shape[-1]
    for i, (dy, dx) in enumerate(offsets):
        out[i] = padded[i, :, dy : dy + s, dx : dx + s]
    return out


def train_omniglot_encoder(
    background: OmniglotSet,
    time_budget_s: float = 1200.0,
    max_epochs: int = 30,
    seed: int = 0,
    save: bool = True,
    rotations: bool = False,
    batch_size: int = 64,
    lr: float = 2e-3,
    cache_dir: Path | None = None,
) -> tuple[Conv4Encoder, TrainReport]:
    """Train conv4-omniglot on the background split only (classification pre-training), and save it.

    Classes: the background characters (with rotations, also their
    90/180/270-degree rotations as new classes: more classes, 4x the steps per
    epoch); inputs: 28 x 28 greyscale standardised with the split's mean and std,
    randomly shifted by up to 2 pixels. The evaluation split is never seen.
    """
    spec = conv4.CONV4_SPECS["conv4-omniglot"]
    if rotations:
        flat, labels = _rotation_classes(background.images)
    else:
        flat = background.images.reshape(-1, *background.images.shape[2:])
        labels = np.repeat(np.arange(len(background)), background.images.shape[1])
    mean = float(flat.mean() / 255.0)
    std = float(flat.std() / 255.0)
    # an (n, s, s) uint8 array is a sequence of greyscale images; conv4_input converts it in one go
    x = conv4.conv4_input(cast(Sequence[np.ndarray], flat), 1, spec.input_size, [mean], [std])
    net, report, meta = conv4.train_conv4(
        x,
        labels,
        channels=1,
        time_budget_s=time_budget_s,
        max_epochs=max_epochs,
        batch_size=batch_size,
        lr=lr,
        seed=seed,
        augment=_shift_augment,
        desc="training conv4-omniglot",
    )
    classes = f"{len(background)} characters" + (" x 4 rotations" if rotations else "")
    meta.update(
        {
            "mean": [mean],
            "std": [std],
            "data": f"omniglot {background.split} ({classes})",
            "batch_size": batch_size,
            "lr": lr,
        }
    )
    encoder = Conv4Encoder.from_model(spec, net, meta)
    if save:
        encoder.sha256 = conv4.save_checkpoint(spec.checkpoint_path(cache_dir), net, meta)
    return encoder, report


def omniglot_encoder(
    background_source: str | Path,
    time_budget_s: float = 1200.0,
    retrain: bool = False,
    cache_dir: Path | None = None,
    seed: int = 0,
) -> tuple[Conv4Encoder, TrainReport | None]:
    """The saved conv4-omniglot if its checksum holds, else one trained now on the background split and saved.

    Returns (encoder, report of the training done now, or None when reused).
    """
    if not retrain:
        try:
            return conv4.load_conv4("conv4-omniglot", cache_dir), None
        except FastvgError:
            log.info("no usable conv4-omniglot checkpoint; training one")
    background = load_omniglot(background_source, "background")
    return train_omniglot_encoder(background, time_budget_s=time_budget_s, seed=seed, cache_dir=cache_dir)
