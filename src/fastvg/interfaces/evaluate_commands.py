"""`fastvg evaluate`, `fastvg calibration` and `fastvg train-episodic`: few-shot heads on any ImageFolder tree."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

from fastvg.config import DEFAULT_ENCODER, DEFAULT_HEAD
from fastvg.errors import FastvgError
from fastvg.interfaces.options import add_model_options, dataset_folder, report_skipped
from fastvg.memory.labels import printable


def register(sub: argparse._SubParsersAction) -> None:
    """Add `evaluate`, `calibration` and `train-episodic`."""
    p = sub.add_parser("evaluate", help="few-shot accuracy of a head on random episodes of an ImageFolder tree")
    _data_options(p)
    p.add_argument("--ways", type=int, default=5, help="labels per episode (default 5)")
    p.add_argument("--shots", type=int, default=5, help="support images per label (default 5)")
    p.add_argument(
        "--queries", type=int, default=None, help="query images per label, never in the support (default 10)"
    )
    p.add_argument("--episodes", type=int, default=100, help="episodes to average over (default 100)")
    p.add_argument(
        "--protocol",
        choices=("standard", "thesis"),
        default="standard",
        help="thesis: SPEC Experiment 3, a fixed query set of --queries images per label "
        "(10 on SOTA), supports drawn from the rest",
    )
    p.add_argument(
        "--calibration",
        action="store_true",
        help="also print tier precision, ECE and open-set figures (as `fastvg calibration`)",
    )
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "calibration",
        help="does the confidence mean what it says? tier precision, ECE, AUROC "
        "(tiers from the confidence model each episode's support fits)",
    )
    _data_options(p)
    p.add_argument("--ways", type=int, default=20, help="labels per closed-set episode (default 20)")
    p.add_argument("--shots", type=int, default=5, help="support images per label (default 5)")
    p.add_argument("--queries", type=int, default=10, help="query images per label (default 10)")
    p.add_argument("--episodes", type=int, default=50, help="episodes (default 50)")
    p.add_argument(
        "--taught",
        default="1,10",
        metavar="N,N",
        help="numbers of taught labels for the open-set figures (default 1,10)",
    )
    p.set_defaults(func=cmd_calibration)

    p = sub.add_parser("train-episodic", help="meta-train a Matching Network head on episodes and save it")
    p.add_argument("dataset", help="ImageFolder tree (<label>/<image>) of background labels")
    p.add_argument("--out", required=True, metavar="FILE", help="where to save the head (.npz)")
    p.add_argument("--head", default="matching", help="matching or matching-fce (default matching)")
    p.add_argument("--encoder", default=None, help=f"image encoder (default {DEFAULT_ENCODER})")
    p.add_argument("--ways", type=int, default=5, help="labels per episode (default 5)")
    p.add_argument("--shots", type=int, default=5, help="support images per label (default 5)")
    p.add_argument("--queries", type=int, default=5, help="query images per label (default 5)")
    p.add_argument("--episodes", type=int, default=500, help="training episodes (default 500)")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial weights and the episodes")
    _label_options(p)
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE", help="head parameter")
    p.add_argument("--cache", metavar="DIR", default=None, help="feature cache directory")
    p.set_defaults(func=cmd_train_episodic)


def _label_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--labels", default=None, metavar="A,B", help="use only these labels")
    p.add_argument("--exclude", default=None, metavar="A,B", help="leave these labels out")


def _data_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "dataset",
        help="ImageFolder tree: one folder of images per label, e.g. ../shared/datasets/sota; "
        "or sota, found where `fastvg data get sota` puts it",
    )
    add_model_options(p)
    p.add_argument(
        "--head-file", default=None, metavar="FILE", help="a head saved by `fastvg train-episodic` (instead of --head)"
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="head parameter, e.g. --param scale=20 (repeatable)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes and of the head (default 0)")
    _label_options(p)
    p.add_argument("--cache", metavar="DIR", default=None, help="feature cache directory (default: per-user cache)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def parse_params(items: Sequence[str]) -> dict[str, object]:
    """KEY=VALUE strings -> dict; values are JSON when they parse (numbers, true, null), else strings."""
    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise FastvgError(f"--param takes KEY=VALUE, got {item!r}.")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _split(text: str | None) -> list[str] | None:
    return [t.strip() for t in text.split(",") if t.strip()] if text else None


def _wanted_labels(args: argparse.Namespace, root: Path) -> list[str] | None:
    from fastvg.experiments.datasets import imagefolder_paths

    wanted = _split(args.labels)
    if args.exclude:
        drop = set(_split(args.exclude) or [])
        wanted = [lbl for lbl in (wanted or sorted(imagefolder_paths(root))) if lbl not in drop]
    return wanted


def _at_least(value: int | None, least: int, option: str) -> None:
    if value is not None and value < least:
        raise FastvgError(f"{option} must be at least {least}, got {value}.")


def check_arguments(args: argparse.Namespace, queries: int | None = None) -> Path:
    """Every argument checked before any image is encoded; FastvgError (exit 2, one line) on the first bad one.

    Returns the data set folder. queries: the query count the command will use.
    """
    from fastvg.experiments.datasets import imagefolder_paths
    from fastvg.fewshot.episodes import check_episode_size
    from fastvg.fewshot.evaluation import head_factory
    from fastvg.vision.encoders import available_encoders

    for option in ("ways", "shots", "queries", "episodes"):
        _at_least(getattr(args, option, None), 1, f"--{option}")
    if getattr(args, "lr", None) is not None and not args.lr > 0:
        raise FastvgError(f"--lr must be above 0, got {args.lr}.")
    encoder = args.encoder or DEFAULT_ENCODER
    if encoder not in available_encoders():
        raise FastvgError(f"Unknown encoder {encoder!r}; choose one of: {', '.join(available_encoders())}.")
    if not getattr(args, "head_file", None):
        head_factory(args.head or DEFAULT_HEAD, args.seed, parse_params(args.param))  # name and parameters
    root = dataset_folder(args.dataset)
    tree = imagefolder_paths(root)
    wanted = _wanted_labels(args, root)
    if wanted is not None:
        unknown = [lbl for lbl in wanted if lbl not in tree]
        if unknown:
            raise FastvgError(f"{root} has no label(s) {', '.join(unknown)}; it has: {', '.join(sorted(tree))}.")
        tree = {lbl: tree[lbl] for lbl in wanted}
    n_queries = queries if queries is not None else args.queries
    # counts of files: exact duplicates and unusable images can only lower them, so this never refuses wrongly;
    # the thesis protocol needs one query of a label at least (it gives a small label fewer, and says so)
    thesis = getattr(args, "protocol", "standard") == "thesis"
    check_episode_size(tree, args.ways, args.shots, n_queries, 1 if thesis else None)
    return root


def _features(args: argparse.Namespace, root: Path, measure: bool = False):
    from fastvg.experiments.datasets import load_imagefolder

    encoder = args.encoder or DEFAULT_ENCODER
    data = load_imagefolder(root, encoder, args.cache, labels=_wanted_labels(args, root), measure_encode=measure)
    repeats = [
        (str(p.relative_to(data.root)), "the same picture as an earlier image of its label") for p in data.duplicates
    ]
    report_skipped(root, data.unusable, data.left_out + repeats)
    return data


def episode_usage(data, queries_per_label: dict[str, int], queries: int) -> tuple[dict[str, int], list[str]]:
    """What the episodes used of a data set, for the report under its figure: (labels left out -> their
    image count, lines that say so and say when labels gave fewer queries than asked)."""
    left = {lbl: len(x) for lbl, x in data.features.items() if lbl not in queries_per_label}
    lines = []
    if left:
        shown = ", ".join(f"{lbl!r} ({n})" for lbl, n in sorted(left.items())[:5])
        more = f" and {len(left) - 5} more" if len(left) > 5 else ""
        lines.append(
            f"{len(queries_per_label)} of {len(data.features)} labels took part; left out for too few images: "
            f"{shown}{more}"
        )
    short = sorted(n for n in queries_per_label.values() if n < queries)
    if short:
        lines.append(
            f"{len(short)} label(s) had too few images for {queries} queries and gave {short[0]} to {short[-1]} "
            "(the thesis protocol keeps --shots images of each for the support)"
        )
    return left, lines


def _head_spec(args: argparse.Namespace):
    params = parse_params(args.param)
    if args.head_file:
        from fastvg.fewshot.base import load_head

        load_head(args.head_file)  # fail early on a bad file
        return (lambda: load_head(args.head_file)), None
    return args.head or DEFAULT_HEAD, params


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Run the episodes and print accuracy, its 95% CI and timings."""
    from dataclasses import replace

    from fastvg.fewshot.evaluation import evaluate
    from fastvg.fewshot.reliability import DEFAULT_TAUGHT, calibrate

    queries = args.queries if args.queries is not None else 10
    root = check_arguments(args, queries)
    data = _features(args, root, measure=True)
    head, params = _head_spec(args)
    res = evaluate(data.features, args.ways, args.shots, queries, args.episodes, args.seed, head, params, args.protocol)
    res = replace(res, encode_ms_per_image=data.encode_ms_per_image, encoder=data.encoder)
    cal = None
    if args.calibration:
        cal = calibrate(
            data.features,
            args.ways,
            args.shots,
            queries,
            min(args.episodes, 50),
            args.seed,
            head,
            params,
            protocol=args.protocol,
        )
    left, usage = episode_usage(data, res.queries_per_label, queries)
    if args.json:
        out = {
            **res.as_dict(),
            "dataset": str(data.root),
            "labels": len(data.features),
            "labels_left_out": left,
            "unusable_images": len(data.unusable),
            "duplicate_images": len(data.duplicates),
            "left_out": [list(item) for item in data.left_out],
        }
        if cal is not None:
            out["calibration"] = cal.as_dict()
        print(json.dumps(out))
        return 0
    print(
        f"{data.root.name}: {res.ways}-way {res.shots}-shot, {queries} queries per label, {res.episodes} episodes "
        f"(protocol {res.protocol}, seed {res.seed}); head {res.head}, encoder {data.encoder}"
    )
    print(f"accuracy {100 * res.accuracy:.1f}% +/- {100 * res.ci95:.1f}% (95% CI)")
    for line in usage:
        print(printable(line))
    print(
        f"encode {data.encode_ms_per_image:.1f} ms/image; fit {res.fit_ms:.1f} ms/episode; "
        f"predict {res.predict_ms:.1f} ms/episode"
    )
    if cal is not None:
        _print_calibration(cal, DEFAULT_TAUGHT)
    return 0


def _print_calibration(cal, asked: Sequence[int] = ()) -> None:
    """The calibration figures; asked: the taught counts asked for, to say which the labels could not give."""
    print(
        f"calibration ({cal.ways}-way {cal.shots}-shot, {cal.episodes} episodes): accuracy "
        f"{100 * cal.accuracy:.1f}%, ECE {cal.ece:.3f}"
    )
    for tier, fig in cal.tiers.items():
        prec = "-" if fig.precision is None else f"{100 * fig.precision:.1f}%"
        print(f"  {tier:8s} share {100 * fig.share:5.1f}%  precision {prec}")
    for o in cal.open_set:
        print(
            f"  open set, {o.taught} taught label(s): AUROC {o.auroc:.3f}; never-taught queries answered "
            f"'not sure' or 'don't know' {100 * o.never_taught_hedged:.1f}% ('don't know' "
            f"{100 * o.never_taught_unknown:.1f}%, 'This is' {100 * o.never_taught_sure:.1f}%); "
            f"taught queries right {100 * o.taught_accuracy:.1f}%, "
            f"'This is' {100 * o.taught_sure:.1f}%"
        )
    ran = {o.taught for o in cal.open_set}
    for t in (t for t in asked if t not in ran):
        print(
            f"  open set, {t} taught label(s): not run; it needs {t + 1} labels ({t} taught, 1 never taught) "
            f"and {len(cal.queries_per_label)} took part"
        )


def cmd_calibration(args: argparse.Namespace) -> int:
    """Print the calibration figures of a head."""
    from fastvg.fewshot.reliability import calibrate

    try:
        taught = [int(t) for t in (_split(args.taught) or [])]
    except ValueError:
        raise FastvgError(f"--taught takes numbers separated by commas, got {args.taught!r}.") from None
    if any(t < 1 for t in taught):
        raise FastvgError(f"--taught takes numbers of at least 1, got {args.taught!r}.")
    root = check_arguments(args)
    data = _features(args, root)
    head, params = _head_spec(args)
    cal = calibrate(
        data.features, args.ways, args.shots, args.queries, args.episodes, args.seed, head, params, taught=taught
    )
    left, usage = episode_usage(data, cal.queries_per_label, args.queries)
    if args.json:
        print(
            json.dumps(
                {
                    **cal.as_dict(),
                    "encoder": data.encoder,
                    "dataset": str(data.root),
                    "labels": len(data.features),
                    "labels_left_out": left,
                    "taught_not_run": [t for t in taught if t not in {o.taught for o in cal.open_set}],
                    "unusable_images": len(data.unusable),
                    "duplicate_images": len(data.duplicates),
                    "left_out": [list(item) for item in data.left_out],
                }
            )
        )
    else:
        print(f"{data.root.name}: head {cal.head}, encoder {data.encoder}, seed {cal.seed}")
        for line in usage:
            print(printable(line))
        _print_calibration(cal, taught)
    return 0


def cmd_train_episodic(args: argparse.Namespace) -> int:
    """Meta-train a head on episodes of the background labels and save it."""
    from fastvg.fewshot import create_head
    from fastvg.fewshot.base import save_head
    from fastvg.fewshot.strategies import train_episodic_head

    root = check_arguments(args)
    if getattr(create_head(args.head), "init_module", None) is None:
        raise FastvgError(f"The {args.head} head has nothing to meta-train; use --head matching or matching-fce.")
    data = _features(args, root)
    head = train_episodic_head(
        args.head,
        data.features,
        args.ways,
        args.shots,
        args.queries,
        args.episodes,
        args.seed,
        args.lr,
        parse_params(args.param),
    )
    path = save_head(head, args.out)
    losses = head.loss_history_
    tail = losses[-min(50, len(losses)) :]
    print(
        f"Saved {args.head} meta-trained on {len(data.features)} labels of {data.root.name} "
        f"({args.episodes} episodes of {args.ways}-way {args.shots}-shot; mean loss of the last {len(tail)}: "
        f"{sum(tail) / max(len(tail), 1):.3f}) to {path}. Use it with `fastvg evaluate DIR --head-file {path}`."
    )
    return 0
