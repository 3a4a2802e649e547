"""`fastvg data get {sota,omniglot}` and `fastvg data where`: the public data sets the commands read by default."""

from __future__ import annotations

import argparse

from fastvg.errors import FastvgError


def register(sub: argparse._SubParsersAction) -> None:
    """Add `data get` and `data where`."""
    from fastvg.data import DATA_ENV, DATASETS

    p = sub.add_parser("data", help="download the public data sets (SOTA, Omniglot) or show where they are found")
    verbs = p.add_subparsers(dest="data_command", metavar="ACTION", required=True)
    g = verbs.add_parser("get", help="download a data set's public original, checked file by file (SHA-256)")
    g.add_argument("name", choices=sorted(DATASETS), help="which data set")
    g.add_argument(
        "--dir",
        metavar="DIR",
        default=None,
        help="download into DIR/<name> (default: the per-user data folder, where every command "
        f"looks; with DIR, set ${DATA_ENV}=DIR or pass --data DIR)",
    )
    g.set_defaults(func=cmd_data_get)
    w = verbs.add_parser(
        "where", help="where each data set is found (--data, $FASTVG_DATA, ../shared/datasets, the per-user folder)"
    )
    w.set_defaults(func=cmd_data_where)


def cmd_data_get(args: argparse.Namespace) -> int:
    """Download (or finish downloading) a data set and say where it is."""
    from fastvg.data import dataset, get_dataset

    ds = dataset(args.name)
    n = len(ds.files())
    print(f"Getting {ds.title} ({n} files) from {ds.source}, each checked against its pinned SHA-256 ...")
    folder = get_dataset(args.name, args.dir)
    print(f"{ds.title} is in {folder}. {ds.credit}.")
    return 0


def cmd_data_where(args: argparse.Namespace) -> int:
    """One line per data set: the folder the commands would read, or the command that fetches it."""
    from fastvg.data import DATASETS, find_dataset

    for name in DATASETS:
        try:
            print(f"{name}: {find_dataset(name)}")
        except FastvgError as exc:
            print(f"{name}: {exc}")
    return 0
