"""The one progress helper: tqdm bars on stderr, silent when FASTVG_PROGRESS=0."""
from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")


def progress_enabled() -> bool:
    """Bars are shown unless FASTVG_PROGRESS=0 (tests, piped runs that want clean stderr)."""
    return os.environ.get("FASTVG_PROGRESS", "1") != "0"


def progress(iterable: Iterable[T], total: int | None = None, desc: str = "", unit: str = "it") -> Iterator[T]:
    """Wrap an iterable in a progress bar on stderr."""
    return iter(tqdm(iterable, total=total, desc=desc, unit=unit, file=sys.stderr,
                     disable=not progress_enabled(), leave=False, dynamic_ncols=True))


def bar(total: int, desc: str = "", unit: str = "it") -> tqdm:
    """A manual progress bar (call .update(n), close it) on stderr."""
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr,
                disable=not progress_enabled(), leave=False, dynamic_ncols=True)
