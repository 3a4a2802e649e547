"""miniImageNet (Vinyals et al. 2016; splits of Ravi and Larochelle 2017) for Experiment 2.

The standard layout, as most few-shot code expects it::

    <root>/images/<filename>.jpg      all 60,000 images (84 x 84 in the usual release)
    <root>/train.csv                  header "filename,label", 64 classes x 600 images
    <root>/val.csv                    16 classes
    <root>/test.csv                   20 classes

The data is not redistributed with fastvg (it is a subset of ImageNet, under
ImageNet's terms). :data:`HOW_TO_GET` says where to get it; point
``fastvg experiment 2 --miniimagenet DIR`` (or $FASTVG_MINIIMAGENET) at <root>.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path

from fastvg.errors import DatasetError

#: Environment variable naming the miniImageNet root when --miniimagenet is not given.
MINIIMAGENET_ENV = "FASTVG_MINIIMAGENET"
SPLITS = ("train", "val", "test")

HOW_TO_GET = """miniImageNet is not on this machine. To run Experiment 2:
  1. Get the split files train.csv, val.csv, test.csv of Ravi and Larochelle (2017) from
     https://github.com/twitter-research/meta-learning-lstm/tree/master/data/miniImagenet
  2. Get the images: either build them from ImageNet (ILSVRC-2012 train set, your own ImageNet
     account) with a script such as https://github.com/yaoyao-liu/mini-imagenet-tools, or use a
     published 84 x 84 copy whose terms you accept.
  3. Lay them out as <root>/images/<filename>.jpg next to <root>/train.csv, val.csv, test.csv, then run
       fastvg experiment 2 --miniimagenet <root>      (or set FASTVG_MINIIMAGENET=<root>)"""


@dataclass
class MiniImageNetSplit:
    """One split: image paths per class (wnid), classes in file order."""

    name: str
    classes: list[str]
    files: dict[str, list[Path]]

    def __len__(self) -> int:
        return sum(len(v) for v in self.files.values())


def default_miniimagenet_dir() -> Path | None:
    """$FASTVG_MINIIMAGENET if set."""
    env = os.environ.get(MINIIMAGENET_ENV)
    return Path(env).expanduser() if env else None


def load_split(root: str | Path, split: str, check_files: bool = True) -> MiniImageNetSplit:
    """Read <root>/<split>.csv (filename,label) and resolve every file under <root>/images."""
    if split not in SPLITS:
        raise DatasetError(f"Unknown miniImageNet split {split!r}; use one of {SPLITS}.")
    r = Path(root)
    csv_path = r / f"{split}.csv"
    if not csv_path.is_file():
        raise DatasetError(f"No {csv_path}.\n{HOW_TO_GET}")
    images = r / "images"
    files: dict[str, list[Path]] = {}
    with open(csv_path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or [h.strip().lower() for h in header[:2]] != ["filename", "label"]:
            raise DatasetError(f"{csv_path} must start with the header 'filename,label', got {header}.")
        for row in reader:
            if len(row) < 2 or not row[0].strip():
                continue
            path = images / row[0].strip()
            if check_files and not path.is_file():
                raise DatasetError(
                    f"{csv_path} lists {row[0]} but {path} does not exist; put every image under <root>/images/."
                )
            files.setdefault(row[1].strip(), []).append(path)
    if not files:
        raise DatasetError(f"{csv_path} lists no images.")
    return MiniImageNetSplit(name=split, classes=list(files), files=files)


def load_miniimagenet(root: str | Path | None) -> dict[str, MiniImageNetSplit]:
    """All three splits; raises DatasetError with :data:`HOW_TO_GET` when the root is missing."""
    if root is None or not Path(root).is_dir():
        where = f" ({root} is not a folder)" if root is not None else ""
        raise DatasetError(f"No miniImageNet folder given{where}.\n{HOW_TO_GET}")
    splits = {s: load_split(root, s) for s in SPLITS}
    seen: dict[str, str] = {}
    for s, split in splits.items():
        for c in split.classes:
            if c in seen:
                raise DatasetError(f"Class {c} is in both {seen[c]}.csv and {s}.csv; the splits must be disjoint.")
            seen[c] = s
    return splits
