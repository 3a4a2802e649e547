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
    return iter(
        tqdm(
            iterable,
            total=total,
            desc=desc,
            unit=unit,
            file=sys.stderr,
            disable=not progress_enabled(),
            leave=False,
            dynamic_ncols=True,
        )
    )


def bar(total: int | None, desc: str = "", unit: str = "it", unit_scale: bool = False) -> tqdm:
    """A manual progress bar (call .update(n), close it) on stderr; unit_scale: 1.2MB rather than 1234567B."""
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        unit_scale=unit_scale,
        file=sys.stderr,
        disable=not progress_enabled(),
        leave=False,
        dynamic_ncols=True,
    )


def follow_budget(pb: tqdm, done: int, elapsed_s: float, budget_s: float, most: int) -> None:
    """Set a bar's total to the steps a time budget allows at the rate so far, so its ETA ends with the budget.

    done: steps so far; most: the steps there would be without the budget.
    The total never drops below done nor exceeds most.
    """
    if done <= 0 or elapsed_s <= 0:
        return
    allowed = round(done * budget_s / elapsed_s)
    total = max(done, min(most, allowed))
    if total != pb.total:
        pb.total = total
        pb.refresh()
