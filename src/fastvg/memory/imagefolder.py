"""An ImageFolder tree as a person gives it (``<label>/<image>``): its labels, their images, and what
was left out and why.

Every command that reads a photo folder (``memory import``, ``evaluate``, ``calibration``,
``simulate``, ``evaluate-scenes``, ``train-episodic``, the thesis experiments, the bench) reads it
with :func:`scan_imagefolder`, so each sees the same labels and images and says the same about the
rest. A folder is a label when its name can be one (:func:`~fastvg.memory.labels.normalise_label`)
and it holds images directly; two folders whose names are the same label ("Cup" and "cup", "apple"
and "apple_") are refused rather than merged or kept apart without a word, since the agent would
store both under one label. Hidden entries (a leading dot: ``.DS_Store``, macOS's ``._`` files) and
the system files of file managers (``Thumbs.db``, ``desktop.ini``) are skipped without a note;
everything else that is not used (a hidden label folder, a folder inside a label folder, a file that
is not an image, a broken link) is listed in :attr:`ImageFolderTree.left_out`. A folder given one
level too high or too low (the parent of the tree, or one label's folder) is refused with the
folder to give instead.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from fastvg.data import with_fetch_hint
from fastvg.errors import DatasetError, InvalidLabelError
from fastvg.memory.labels import normalise_label
from fastvg.vision.preprocess import IMAGE_SUFFIXES, list_images

#: Files that file managers put into folders of photos (lower case); skipped without a note.
SYSTEM_FILES = frozenset({"thumbs.db", "ehthumbs.db", "desktop.ini", "icon\r"})
#: Image formats people have that fastvg cannot decode, and what to do about each (lower-case suffix).
UNSUPPORTED_IMAGES = {
    ".heic": "a HEIC photo (an iPhone's format), which fastvg cannot read; export it as JPEG",
    ".heif": "a HEIF photo, which fastvg cannot read; export it as JPEG",
    ".avif": "an AVIF image, which fastvg cannot read; save it as PNG or JPEG",
    ".svg": "a vector drawing (SVG); save it as PNG",
    ".dng": "a camera raw file; export it as JPEG",
    ".cr2": "a camera raw file; export it as JPEG",
    ".nef": "a camera raw file; export it as JPEG",
    ".arw": "a camera raw file; export it as JPEG",
}
LAYOUT = "one sub-folder of images per label (<label>/<image>.jpg)"


@dataclass(frozen=True)
class ImageFolderTree:
    """The labels of an ImageFolder tree and what was left out of it.

    images: folder name -> its image files (natural order), folders sorted by name;
    labels: folder name -> the label the memory stores it under (distinct);
    left_out: (what, why) of each folder or file not used, ``what`` relative to root.
    """

    root: Path
    images: dict[str, list[Path]]
    labels: dict[str, str]
    left_out: list[tuple[str, str]] = field(default_factory=list)


def scan_imagefolder(root: str | Path) -> ImageFolderTree:
    """Read an ImageFolder tree; DatasetError (one line that says what to give) when it cannot be used."""
    root = Path(root).expanduser()
    if not root.exists():
        raise DatasetError(with_fetch_hint(f"No such folder: {root}. Pass a folder with {LAYOUT}.", root))
    if not root.is_dir():
        raise DatasetError(f"{root} is a file, not a folder. Pass a folder with {LAYOUT}.")
    images: dict[str, list[Path]] = {}
    labels: dict[str, str] = {}
    left_out: list[tuple[str, str]] = []
    owner: dict[str, str] = {}  # label -> the folder that holds it
    for sub in sorted(_entries(root), key=lambda p: p.name):
        if not sub.is_dir():
            continue
        files = list_images(sub)
        if sub.name.startswith("."):
            if files:
                left_out.append((sub.name, "a hidden folder (its name starts with a dot)"))
            continue
        if not files:
            left_out.append((sub.name, _why_no_images(sub)))
            continue
        try:
            label = normalise_label(sub.name)
        except InvalidLabelError as exc:
            left_out.append((sub.name, f"its name cannot be a label: {exc}"))
            continue
        if label in owner:
            raise DatasetError(one_label_twice(owner[label], sub.name, label, str(root)))
        owner[label] = sub.name
        images[sub.name], labels[sub.name] = files, label
        left_out.extend(_not_images(sub, files))
    if not images:
        raise DatasetError(_no_labels(root, left_out))
    return ImageFolderTree(root, images, labels, left_out)


def one_label_twice(first: str, second: str, label: str, where: str) -> str:
    """The refusal of two folders whose names are one label: the agent would store both under it."""
    return (
        f"The folders {first!r} and {second!r} of {where} are both the label {label!r} (a label ignores case, "
        "spaces and underscores); merge them into one folder or rename one."
    )


def _entries(folder: Path) -> list[Path]:
    """The entries of a folder; one that cannot be listed is refused in one line."""
    try:
        return list(folder.iterdir())
    except OSError as exc:
        raise DatasetError(f"Cannot read the folder {folder}: {exc.strerror or exc}.") from None


def _why_no_images(folder: Path) -> str:
    """Why a folder that holds no image files directly is no label, in words."""
    nested = sum(1 for p in _entries(folder) if p.is_dir() and not p.name.startswith(".") and list_images(p))
    if nested:
        return f"no images directly inside, only in {nested} sub-folder(s); a label's images go in its own folder"
    return "no images in it"


def _not_images(folder: Path, images: Iterable[Path]) -> list[tuple[str, str]]:
    """(what, why) of the entries of a label folder that are not its images (hidden and system files aside)."""
    used = set(images)
    out = []
    for p in sorted(_entries(folder), key=lambda p: p.name):
        if p in used or p.name.startswith(".") or p.name.lower() in SYSTEM_FILES:
            continue
        what = f"{folder.name}/{p.name}"
        if p.is_dir():
            n = len(list_images(p))
            if n:
                out.append((what, f"a folder inside a label folder; its {n} image(s) are not the label's"))
        elif not p.exists():
            out.append((what, "a link to nothing"))
        elif p.suffix.lower() in UNSUPPORTED_IMAGES:
            out.append((what, UNSUPPORTED_IMAGES[p.suffix.lower()]))
        elif p.suffix.lower() not in IMAGE_SUFFIXES:
            out.append((what, f"not an image file (fastvg reads {', '.join(IMAGE_SUFFIXES)})"))
        else:
            out.append((what, "not a regular file"))
    return out


def _no_labels(root: Path, left_out: list[tuple[str, str]]) -> str:
    """The one-line refusal of a tree with no label folders: what was given instead, and what to give."""
    if list_images(root):
        return (
            f"{root} holds images but no label folders: it looks like one label's folder. Pass the folder above "
            f"it, with {LAYOUT}."
        )
    trees = [
        sub for sub in sorted(_entries(root)) if sub.is_dir() and not sub.name.startswith(".") and _has_labels(sub)
    ]
    if trees:
        shown = " or ".join(str(t) for t in trees[:2]) + (
            f" (or one of {len(trees) - 2} more)" if len(trees) > 2 else ""
        )
        return f"{root} is one level too high: its folders hold folders of images. Pass {shown}."
    why = f" ({left_out[0][0]}: {left_out[0][1]})" if left_out else ""
    return f"{root} has no label folders with images{why}. Pass a folder with {LAYOUT}."


def _has_labels(folder: Path) -> bool:
    """Whether a folder holds at least one sub-folder with images (is itself an ImageFolder tree)."""
    return any(p.is_dir() and not p.name.startswith(".") and list_images(p) for p in _entries(folder))


def describe_left_out(left_out: list[tuple[str, str]], shown: int = 3) -> list[str]:
    """One line per reason of what was left out ("reason: a, b, c and 4 more"), in order of first appearance."""
    by_reason: dict[str, list[str]] = {}
    for what, why in left_out:
        by_reason.setdefault(why, []).append(what)
    lines = []
    for why, whats in by_reason.items():
        names = ", ".join(repr(w) for w in whats[:shown]) + (
            f" and {len(whats) - shown} more" if len(whats) > shown else ""
        )
        lines.append(f"{names}: {why}")
    return lines
