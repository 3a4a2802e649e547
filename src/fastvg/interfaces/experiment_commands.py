"""`fastvg experiment {1,2,3,4,5,all}` (the thesis's experiments: tables, JSON, plots) and `fastvg simulate`."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from fastvg.interfaces.options import add_model_options, dataset_folder, report_skipped

EXPERIMENT_HELP = """experiments (SPEC section 3):
  1    Omniglot: Conv-4 trained here on the background split (once, then reused), online strategy
  2    miniImageNet: encoder trained on train+val vs ImageNet-pretrained (needs --miniimagenet DIR)
  3    SOTA: every encoder x every head, plus a Conv-4 trained on SOTA only
  4    support set from another domain (--support-from DIR, else a generated augmented tree)
  5    learning a new label: 1..5 shots against 19 known labels, unbalanced and balanced
  all  1 to 5 (2 only when miniImageNet is given)"""


def register(sub: argparse._SubParsersAction) -> None:
    """Add `experiment`."""
    p = sub.add_parser(
        "experiment",
        help="reproduce the thesis's experiments (tables, JSON, plots)",
        description="Reproduce the thesis's experiments; writes experiment<N>.md/.json/.png to --out.",
        epilog=EXPERIMENT_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("which", choices=["1", "2", "3", "4", "5", "all"], help="experiment number or all")
    p.add_argument(
        "--repeats",
        type=int,
        default=None,
        metavar="R",
        help="random support draws per cell besides the fixed-seed draw "
        "(default: 10 in experiments 1, 2 and 4; 3 in 3; 5 in 5)",
    )
    p.add_argument("--out", default="experiments-out", metavar="DIR", help="output folder (default experiments-out)")
    p.add_argument("--quick", action="store_true", help="a reduced run (few settings and draws, tiny training)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fixed draw (repeats use seed+1+r)")
    p.add_argument(
        "--data",
        metavar="DIR",
        default=None,
        help="folder holding sota/ and omniglot/ (default: the first of $FASTVG_DATA, ../shared/datasets "
        "and the per-user folder of `fastvg data get` that holds each)",
    )
    p.add_argument("--sota", metavar="DIR", default=None, help="SOTA ImageFolder tree (default DATA/sota)")
    p.add_argument(
        "--omniglot",
        metavar="DIR",
        default=None,
        help="folder with images_background/evaluation .npz or official .zip (default DATA/omniglot)",
    )
    p.add_argument(
        "--miniimagenet",
        metavar="DIR",
        default=None,
        help="miniImageNet root: images/ + train.csv, val.csv, test.csv (or $FASTVG_MINIIMAGENET)",
    )
    p.add_argument(
        "--support-from",
        metavar="DIR",
        default=None,
        help="experiment 4: ImageFolder tree of support images whose labels match SOTA's",
    )
    p.add_argument(
        "--label-map",
        metavar="FILE",
        default=None,
        help="experiment 4: lines 'external_label,sota_label' when the labels differ",
    )
    p.add_argument("--heads", default=None, metavar="A,B", help="heads to evaluate (default: all registered)")
    p.add_argument(
        "--encoders",
        default=None,
        metavar="A,B",
        help="encoders for experiments 3-5 (default: efficientnet-lite0,1,2 in 3; lite0 in 4, 5)",
    )
    p.add_argument(
        "--train-budget",
        type=float,
        default=None,
        metavar="S",
        help="seconds allowed to train a Conv-4 from scratch "
        "(default 1200 for Omniglot, 120 for SOTA, 600 for miniImageNet)",
    )
    p.add_argument("--retrain", action="store_true", help="experiment 1: train conv4-omniglot again")
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser(
        "simulate",
        help="a simulated tutor teaches a fresh agent objects of an ImageFolder tree",
        description="A simulated tutor (issue 13's protocol) shows objects of DIR to the real agent "
        "on a temporary memory, one frame per turn, and answers as a person would; "
        "prints how often the agent named them right and how far its confidence held.",
    )
    p.add_argument("dataset", metavar="DIR", help="ImageFolder tree (<label>/<image>), or sota / omniglot")
    p.add_argument("--objects", type=int, default=20, metavar="N", help="objects taught (default 20)")
    p.add_argument(
        "--turns-per-object",
        type=int,
        default=12,
        metavar="T",
        help="sightings of each object, each a different image (default 12)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the objects, images and order (default 0)")
    add_model_options(p)
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    p.set_defaults(func=cmd_simulate)


def _names(value: str | None) -> list[str] | None:
    return [v.strip() for v in value.split(",") if v.strip()] if value else None


def check_arguments(args: argparse.Namespace) -> None:
    """The options checked before anything is loaded or trained; FastvgError (exit 2, one line) on a bad one."""
    from fastvg.errors import FastvgError
    from fastvg.experiments.thesis import HEAD_VARIANTS, resolve_head
    from fastvg.fewshot import available_heads
    from fastvg.vision.encoders import available_encoders

    if args.repeats is not None and args.repeats < 0:
        raise FastvgError(f"--repeats must be at least 0, got {args.repeats}.")
    if args.train_budget is not None and not args.train_budget > 0:
        raise FastvgError(f"--train-budget must be above 0 seconds, got {args.train_budget}.")
    heads = available_heads() + sorted(HEAD_VARIANTS)
    for name in _names(args.heads) or []:
        if resolve_head(name)[0] not in available_heads():
            raise FastvgError(f"Unknown head {name!r} in --heads; choose from: {', '.join(heads)}.")
    for name in _names(args.encoders) or []:
        if name not in available_encoders():
            raise FastvgError(
                f"Unknown encoder {name!r} in --encoders; choose from: {', '.join(available_encoders())}."
            )


def cmd_experiment(args: argparse.Namespace) -> int:
    """Run the chosen experiments, write their files, print where they are and their first table."""
    from fastvg.experiments.miniimagenet import HOW_TO_GET, default_miniimagenet_dir
    from fastvg.experiments.thesis import Options, run_experiments

    check_arguments(args)
    opts = Options(
        out=Path(args.out),
        repeats=args.repeats,
        quick=args.quick,
        seed=args.seed,
        data=Path(args.data) if args.data else None,
        sota=args.sota,
        omniglot=args.omniglot,
        miniimagenet=Path(args.miniimagenet) if args.miniimagenet else None,
        support_from=Path(args.support_from) if args.support_from else None,
        label_map=Path(args.label_map) if args.label_map else None,
        heads=_names(args.heads),
        encoders=_names(args.encoders),
        train_budget_s=args.train_budget,
        retrain=args.retrain,
        command="fastvg " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        if sys.argv[1:2] == ["experiment"]
        else f"fastvg experiment {args.which}",
    )
    # the data each chosen experiment reads, found (or its fetch command named) before hours of work
    if args.which in ("1", "all"):
        opts.omniglot_dir()
    if args.which in ("3", "4", "5", "all"):
        opts.sota_dir()
    if args.which == "all" and not (opts.miniimagenet or default_miniimagenet_dir()):
        print("Experiment 2 skipped: " + HOW_TO_GET, file=sys.stderr)
    results = run_experiments(args.which, opts)
    for res in results:
        print(
            f"Experiment {res.number} ({res.title}): {res.seconds:.0f} s -> {opts.out / f'experiment{res.number}.md'}"
        )
        for note in res.notes:
            print(f"  {note}")
        if res.tables:
            print()
            print(res.tables[0].markdown())
    total = sum(r.seconds for r in results)
    print(f"Total: {total:.0f} s; tables, JSON and plots in {opts.out}/")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    """Run one simulated session and print its figures."""
    from fastvg.experiments.simulate import simulate

    unusable: list[tuple[Path, str]] = []
    left_out: list[tuple[str, str]] = []
    res = simulate(
        dataset_folder(args.dataset),
        args.objects,
        args.turns_per_object,
        args.seed,
        encoder=args.encoder,
        head=args.head,
        unusable=unusable,
        left_out=left_out,
    )
    report_skipped(args.dataset, unusable, left_out)
    if args.json:
        print(json.dumps(res.as_dict()))
        return 0

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f}%"

    print(
        f"{Path(args.dataset).name}: {res.objects} objects x {res.turns_per_object} sightings, seed {res.seed}; "
        f"encoder {res.encoder}, head {res.head}"
    )
    print(
        f'named right {pct(res.named_right)} of turns; "This is" said in {pct(res.sure_share)} of turns, '
        f"right {pct(res.sure_precision)}"
    )
    print(
        f'new objects ({res.novel_turns} first sightings with 2+ other labels learned): named "This is" '
        f'{pct(res.novel_named_sure)}, "not sure" or "don\'t know" {pct(res.novel_admitted)}'
    )
    print(f"tutor words per turn {res.tutor_words_per_turn:.2f}; agent {res.ms_per_turn:.1f} ms per turn")
    return 0
