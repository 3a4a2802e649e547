"""`fastvg bench`: encode, recognise, learn and cold-start timings, each beside its baseline, in one run."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fastvg.errors import FastvgError
from fastvg.fewshot import available_heads


def register(sub: argparse._SubParsersAction) -> None:
    """Add `bench`."""
    p = sub.add_parser("bench", help="measure encoding, recognition, learning and cold start on this machine")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--quick", action="store_true", help="10 and 100 labels only, fewer repeats (a smoke run)")
    p.add_argument(
        "--sizes",
        default=None,
        metavar="N,N,...",
        help="label counts to measure (default 10,100,1000,10000; --quick: 10,100)",
    )
    p.add_argument(
        "--head",
        default=None,
        metavar="NAME",
        help=f"classifier head: {', '.join(available_heads())} (default prototype: it learns incrementally)",
    )
    p.add_argument(
        "--sota",
        metavar="DIR",
        default=None,
        help="SOTA ImageFolder tree (default: sota/ in $FASTVG_DATA, ../shared/datasets or the per-user "
        "folder of `fastvg data get sota`)",
    )
    p.set_defaults(func=cmd_bench)


def _sizes(text: str | None, quick: bool) -> list[int]:
    from fastvg.bench import QUICK_SIZES, SIZES

    if text is None:
        return list(QUICK_SIZES if quick else SIZES)
    try:
        sizes = sorted({int(t) for t in text.split(",") if t.strip()})
    except ValueError:
        raise FastvgError(f"--sizes takes label counts separated by commas, e.g. 10,100; got {text!r}.") from None
    if not sizes or sizes[0] < 2:
        raise FastvgError("--sizes needs label counts of at least 2.")
    return sizes


def cmd_bench(args: argparse.Namespace) -> int:
    """Run the bench and print its table (or JSON)."""
    from fastvg.bench import DEFAULT_BENCH_HEAD, format_table, run_bench
    from fastvg.data import find_dataset

    sota = Path(args.sota) if args.sota else find_dataset("sota")
    result = run_bench(
        sota, sizes=_sizes(args.sizes, args.quick), head=args.head or DEFAULT_BENCH_HEAD, quick=args.quick
    )
    print(json.dumps(result) if args.json else format_table(result))
    return 0
