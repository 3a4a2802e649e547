"""`fastvg collect`: capture frames of one object into an ImageFolder tree, the way SOTA was made.

Frames are centre-cropped to a square and resized to 224 x 224, saved as
``OUT/<label>/<label><N>.png`` (numbering continues after existing files), on
Enter at a terminal or every T seconds with --every.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

from fastvg.data import with_fetch_hint
from fastvg.errors import CameraError, FastvgError
from fastvg.interfaces.options import add_camera_option
from fastvg.memory.labels import normalise_label
from fastvg.progress import bar
from fastvg.vision.frames import open_camera
from fastvg.vision.preprocess import resize_square

SIDE = 224


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `collect` sub-command."""
    p = sub.add_parser("collect", help="capture frames of an object into an ImageFolder tree")
    add_camera_option(p)
    p.add_argument("--label", required=True, help="name of the object in front of the camera")
    p.add_argument("--count", type=int, default=20, help="frames to capture (default 20)")
    p.add_argument("--out", required=True, help="root folder of the tree")
    p.add_argument("--every", type=float, default=None, metavar="T", help="capture every T seconds instead of on Enter")
    p.set_defaults(func=cmd_collect)


def square(frame: np.ndarray, side: int = SIDE) -> np.ndarray:
    """Centre-crop to a square and resize to side x side."""
    h, w = frame.shape[:2]
    s = min(h, w)
    top, left = (h - s) // 2, (w - s) // 2
    return resize_square(np.ascontiguousarray(frame[top : top + s, left : left + s]), side)


def next_index(folder: Path, label: str) -> int:
    """The first N such that <label><N>.png is not taken."""
    taken = [
        int(m.group(1))
        for p in folder.glob(f"{label}*.png")
        if (m := re.fullmatch(rf"{re.escape(label)}(\d+)\.png", p.name))
    ]
    return max(taken, default=-1) + 1


def cmd_collect(args: argparse.Namespace) -> int:
    """Capture --count frames from the camera into OUT/<label>/."""
    if args.count < 1:
        raise FastvgError("--count must be at least 1.")
    label = normalise_label(args.label)
    folder = Path(args.out).expanduser() / label
    interactive = args.every is None and sys.stdin.isatty()
    try:
        camera = open_camera(args.camera)
    except CameraError as exc:
        print(f"fastvg: error: {with_fetch_hint(str(exc), args.camera)}", file=sys.stderr)
        return 2
    with camera:
        folder.mkdir(parents=True, exist_ok=True)  # only once a camera opened: a failed one leaves no empty folder
        n = next_index(folder, label)
        saved = _capture(camera, folder, label, n, args, interactive)
    print(f"Saved {saved} frames of {label} in {folder}")
    return 0 if saved else 1


def _capture(camera, folder: Path, label: str, n: int, args: argparse.Namespace, interactive: bool) -> int:
    """Save up to args.count frames of the camera as folder/<label><n>.png, n counting up; how many were saved."""
    saved = 0
    with bar(args.count, desc=f"collecting {label}", unit="frame") as pb:
        while saved < args.count:
            if interactive:
                print(f"Press Enter to capture frame {saved + 1} of {args.count} (Ctrl-D to stop)", file=sys.stderr)
                if not sys.stdin.readline():
                    break
            elif args.every:
                time.sleep(args.every)
            frame = camera.read()
            if frame is None:
                print("The camera has no more frames.", file=sys.stderr)
                break
            Image.fromarray(square(frame)).save(folder / f"{label}{n}.png")
            n += 1
            saved += 1
            pb.update(1)
    return saved
