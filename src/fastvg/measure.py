"""Measurement helpers, one home for them: wall times and memory use of this or another process.

Used by ``fastvg bench`` and the scripts in benchmarks/. Standard library only.
"""

from __future__ import annotations

import resource
import statistics
import time
from collections.abc import Callable


def elapsed_ms(fn: Callable[..., object], *args: object) -> float:
    """Wall time of one call fn(*args), in milliseconds."""
    t0 = time.perf_counter()
    fn(*args)
    return 1000.0 * (time.perf_counter() - t0)


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of fn() in milliseconds over repeats runs (after one warm-up run)."""
    fn()
    return float(statistics.median(elapsed_ms(fn) for _ in range(max(1, repeats))))


def rss_mb(pid: int | str = "self", field: str = "VmRSS") -> float:
    """A process's memory from /proc/<pid>/status in MiB (VmRSS: resident now, VmHWM: its peak); NaN if unreadable."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def peak_rss_mb() -> float:
    """Largest resident set size of this process so far, in MiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
