"""`fastvg memory ...`: look at and edit what the agent knows, from the command line.

Labels are shown as they are said ("desk lamp"; ``--json`` gives the stored
``desk_lamp``). Everything printed that came from a file, an archive or the
store goes through :func:`~fastvg.memory.labels.printable`, so a crafted name
cannot send escape sequences to the terminal.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from fastvg.agent import Agent
from fastvg.config import DEFAULT_ENCODER, Settings, default_memory_dir
from fastvg.errors import FastvgError, MemoryInUseError
from fastvg.interfaces.options import add_memory_option, dataset_folder, report_skipped
from fastvg.memory.labels import normalise_label, printable, spoken_label
from fastvg.memory.store import Memory, memory_dir_state


def register(sub: argparse._SubParsersAction) -> None:
    """Add `memory` and its sub-commands."""
    p = sub.add_parser("memory", help="list, check, import, export and edit the agent's memory")
    msub = p.add_subparsers(dest="memory_command", metavar="ACTION", required=True)

    q = msub.add_parser("list", help="labels with their example counts")
    add_memory_option(q)
    q.add_argument("--json", action="store_true", help='print {"labels": {"apple": 5, ...}}')
    q.add_argument("--examples", action="store_true", help="list every example with its id")
    q.set_defaults(func=cmd_list)

    q = msub.add_parser("check", help="verify that files, rows and features agree (exit 0 only then)")
    add_memory_option(q)
    q.add_argument("--deep", action="store_true", help="also recompute every example's features and compare")
    q.add_argument("--encoder", default=DEFAULT_ENCODER, help=f"encoder for --deep (default {DEFAULT_ENCODER})")
    q.add_argument("--json", action="store_true", help="print the report as JSON")
    q.set_defaults(func=cmd_check)

    q = msub.add_parser("import", help="add the images of an ImageFolder tree (<label>/<image>)")
    q.add_argument(
        "folder",
        help="root of the tree, e.g. ../shared/datasets/sota; or sota, found where `fastvg data get sota` puts it",
    )
    add_memory_option(q)
    q.add_argument("--per-label", type=int, default=None, metavar="N", help="take the first N images of each label")
    q.add_argument(
        "--encoder",
        default=DEFAULT_ENCODER,
        help=f"encode with this encoder while importing (default {DEFAULT_ENCODER})",
    )
    q.set_defaults(func=cmd_import)

    q = msub.add_parser("export", help="write the memory as an ImageFolder tree plus manifest.json")
    q.add_argument("folder", help="a new or empty folder")
    add_memory_option(q)
    q.set_defaults(func=cmd_export)

    from fastvg.interfaces.export_commands import add_export_model_arguments, cmd_export_model

    q = msub.add_parser(
        "export-model", help="write the learned model as one ONNX file (with labels and an onnxruntime example)"
    )
    add_export_model_arguments(q)
    q.set_defaults(func=cmd_export_model)

    q = msub.add_parser("remove", help="remove one example by its id (see list --examples)")
    q.add_argument("id", type=int)
    add_memory_option(q)
    q.set_defaults(func=cmd_remove)

    q = msub.add_parser("forget", help="forget every example of a label")
    q.add_argument("label")
    add_memory_option(q)
    q.set_defaults(func=cmd_forget)

    q = msub.add_parser("rename", help="rename a label (merging into the new one if it exists)")
    q.add_argument("old")
    q.add_argument("new")
    add_memory_option(q)
    q.set_defaults(func=cmd_rename)


def _dir(args: argparse.Namespace):
    return args.memory if args.memory is not None else default_memory_dir()


def cmd_list(args: argparse.Namespace) -> int:
    """Print labels and counts (or every example)."""
    state = memory_dir_state(_dir(args))
    if state in ("missing", "empty") or (state == "memory" and not (Path(_dir(args)) / "memory.sqlite3").exists()):
        # nothing taught there yet: not an error
        print(json.dumps({"labels": {}}) if args.json else "The memory is empty.")
        return 0
    with Memory.open(_dir(args), readonly=True) as mem:  # a file, or a folder that is no memory: an error
        labels = mem.labels()
        if args.json:
            out: dict[str, object] = {"labels": labels}
            if args.examples:
                out["examples"] = [e.as_dict() for e in mem.examples()]
            print(json.dumps(out, ensure_ascii=False))
        elif args.examples:
            for e in mem.examples():
                print(f"{e.id:6d}  {printable(spoken_label(e.label)):20s}  {e.width}x{e.height}  {printable(e.source)}")
        elif not labels:
            print("The memory is empty.")
        else:
            shown = {printable(spoken_label(lbl)): n for lbl, n in labels.items()}
            width = max(len(lbl) for lbl in shown)
            for lbl, n in shown.items():
                print(f"{lbl:{width}s}  {n}")
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    """Run the store's self-check; exit status 0 only when everything agrees."""
    try:
        mem = Memory.open(_dir(args))
    except MemoryInUseError:
        mem = Memory.open(_dir(args), readonly=True)
    with mem:
        encoder = None
        if args.deep:
            from fastvg.vision.encoders import load_encoder

            encoder = load_encoder(args.encoder)
        rep = mem.check(encoder=encoder)
    if args.json:
        print(
            json.dumps(
                {
                    "ok": rep.ok,
                    "examples": rep.examples,
                    "labels": rep.labels,
                    "encoders": rep.encoders,
                    "problems": rep.problems,
                    "recovered": rep.recovered,
                    "in_flight": rep.in_flight,
                    "notes": rep.notes,
                }
            )
        )
    else:
        for line in rep.recovered:
            print(f"recovered: {printable(line)}")
        for line in rep.in_flight:
            print(f"in flight (another process is writing): {printable(line)}")
        for line in rep.notes:
            print(f"note: {printable(line)}")
        for line in rep.problems:
            print(f"problem: {printable(line)}")
        status = "OK" if rep.ok else f"{len(rep.problems)} problem(s)"
        enc = ", ".join(f"{k}: {v}" for k, v in rep.encoders.items()) or "none"
        print(f"{status}: {rep.examples} examples of {rep.labels} labels; features ({enc})")
    return 0 if rep.ok else 1


def cmd_import(args: argparse.Namespace) -> int:
    """Import an ImageFolder tree, encoding as it goes."""
    if args.per_label is not None and args.per_label < 1:
        raise FastvgError("--per-label must be at least 1.")
    folder = dataset_folder(args.folder)
    with Agent.open(_dir(args), Settings(encoder=args.encoder), lazy=True) as agent:
        rep = agent.import_folder(folder, per_label=args.per_label)
    for msg in rep.refused:  # one line per image, each named (benchmarks/robustness.py reads them)
        print(f"skipped: {printable(msg)}", file=sys.stderr)
    report_skipped(folder, (), rep.left_out)  # the lines of every command that reads a photo folder
    left = f", {len(rep.left_out)} other files or folders left out" if rep.left_out else ""
    print(
        f"Imported {rep.added} examples ({rep.skipped_duplicates} already there, {len(rep.refused)} unreadable "
        f"images skipped{left}); the memory now holds {sum(rep.labels.values())} examples of {len(rep.labels)} labels."
    )
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """Export as an ImageFolder tree."""
    with Memory.open(_dir(args), readonly=True) as mem:
        n = mem.export_folder(args.folder)
    print(f"Exported {n} examples to {printable(args.folder)}")
    return 0


def cmd_remove(args: argparse.Namespace) -> int:
    """Remove one example."""
    with Agent.open(_dir(args), lazy=True) as agent:  # lazy: no encoder or head is loaded for an edit
        ex = agent.remove_example(args.id)
    print(f"Removed example {ex.id} of {printable(spoken_label(ex.label))}.")
    return 0


def cmd_forget(args: argparse.Namespace) -> int:
    """Forget a label."""
    label = normalise_label(args.label)
    with Agent.open(_dir(args), lazy=True) as agent:
        n = agent.forget(label)
    if n == 0:
        raise FastvgError(f"There is no label {spoken_label(label)!r}; `fastvg memory list` shows the labels.")
    print(f"Forgot {printable(spoken_label(label))} ({n} examples).")
    return 0


def cmd_rename(args: argparse.Namespace) -> int:
    """Rename a label."""
    with Agent.open(_dir(args), lazy=True) as agent:
        n = agent.rename(args.old, args.new)
    print(
        f"Renamed {printable(spoken_label(normalise_label(args.old)))} to "
        f"{printable(spoken_label(normalise_label(args.new)))} ({n} examples)."
    )
    return 0
