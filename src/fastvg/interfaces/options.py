"""Command-line options shared by several sub-commands, defined once."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from fastvg.config import DEFAULT_ENCODER, DEFAULT_HEAD, ENCODER_ENV, MEMORY_ENV
from fastvg.fewshot import available_heads
from fastvg.vision.encoders import available_encoders


def add_memory_option(parser: argparse.ArgumentParser) -> None:
    """--memory DIR (default $FASTVG_MEMORY or the per-user data dir)."""
    parser.add_argument(
        "--memory",
        metavar="DIR",
        default=None,
        help=f"memory directory (default: ${MEMORY_ENV} or the per-user data folder)",
    )


def add_model_options(parser: argparse.ArgumentParser) -> None:
    """--encoder NAME and --head NAME; the help lists the registered names (the registries import nothing)."""
    parser.add_argument(
        "--encoder",
        default=DEFAULT_ENCODER,
        metavar="NAME",
        help=f"image encoder: {', '.join(available_encoders())} (default {DEFAULT_ENCODER}, "
        f"or ${ENCODER_ENV}; -flip: mirror test-time augmentation; -int8: int8 quantised, "
        "about half the CPU time; -gem / -gem-l2: generalised-mean pooling (-l2: normalised); "
        "-sqrt: power-transformed features; see docs/accuracy.md)",
    )
    parser.add_argument(
        "--head",
        default=DEFAULT_HEAD,
        metavar="NAME",
        help=f"few-shot classifier head: {', '.join(available_heads())} (default {DEFAULT_HEAD})",
    )


def add_stream_option(parser: argparse.ArgumentParser) -> None:
    """--no-stream-fusion: recognise every frame of a live camera alone (Settings.stream_fusion)."""
    parser.add_argument(
        "--no-stream-fusion",
        dest="stream_fusion",
        action="store_false",
        help='recognise every frame of a live camera alone; by default the live guess and "What is this?" '
        "read the camera's last frames (up to 3, 2 s) that show the same object (docs/accuracy.md)",
    )


def add_camera_option(parser: argparse.ArgumentParser, default: str = "0") -> None:
    """--camera SPEC: 0, a video file or URL, dir:PATH, image:PATH or sim."""
    parser.add_argument(
        "--camera",
        default=default,
        metavar="SPEC",
        help="frame source: an OpenCV device number (0), a video file or stream URL, "
        f"dir:PATH, image:PATH or sim (default {default})",
    )


def report_skipped(
    root: Path | str, unusable: Sequence[tuple[Path, str]], left_out: Sequence[tuple[str, str]] = ()
) -> None:
    """What a command left out of a photo folder, on stderr: one line for the images that could not be read,
    one per reason for the folders and files its scan did not take (ImageFolderTree.left_out)."""
    import sys

    from fastvg.memory.imagefolder import describe_left_out
    from fastvg.memory.labels import printable

    if unusable:
        n, shown = len(unusable), 3
        reasons = "; ".join(why for _, why in unusable[:shown]) + (f"; and {n - shown} more" if n > shown else "")
        print(
            printable(f"fastvg: skipped {n} unusable image{'s' if n > 1 else ''} in {root}: {reasons}"), file=sys.stderr
        )
    for line in describe_left_out(list(left_out)):
        print(printable(f"fastvg: left out of {root}: {line}"), file=sys.stderr)


def dataset_folder(text: str) -> Path:
    """A data set argument: the folder given, or a public data set's name (sota, omniglot) found by fastvg.data.

    So `fastvg evaluate sota`, `fastvg simulate sota` and `fastvg evaluate-scenes sota` find SOTA the same way
    (and say the one command that fetches it when it is nowhere).
    """
    from fastvg.data import DATASETS, find_dataset

    given = Path(text).expanduser()
    if not given.exists() and text in DATASETS:
        return find_dataset(text)
    return given
