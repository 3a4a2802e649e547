"""`fastvg evaluate-scenes`: grounding (locate, detect, pointing, left / right) on scenes composed from a folder."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

from fastvg.errors import FastvgError
from fastvg.interfaces.options import add_model_options, dataset_folder, report_skipped


def register(sub: argparse._SubParsersAction) -> None:
    """Add `evaluate-scenes`."""
    p = sub.add_parser(
        "evaluate-scenes",
        help="grounding on scenes composed from an ImageFolder tree (locate, detect, pointing)",
        description="Compose 640 x 480 scenes of 2 to 4 object images on plain or textured backgrounds, teach "
        "every label from its first --shots images (never in a scene) and report localisation, "
        "detect precision / recall, pointed naming and left / right answers (docs/grounding.md).",
    )
    p.add_argument(
        "dataset", help="ImageFolder tree: one folder of images per label, e.g. ../shared/datasets/sota; or sota"
    )
    add_model_options(p)
    p.add_argument(
        "--objects",
        default="2..4",
        metavar="N..M",
        help="objects per scene: a range 2..4, a list 2,4 or one number (default 2..4)",
    )
    p.add_argument("--scenes", type=int, default=50, help="scenes per number of objects (default 50)")
    p.add_argument("--shots", type=int, default=5, help="images per label taught, never in a scene (default 5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenes (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_evaluate_scenes)


def parse_objects(text: str) -> tuple[int, ...]:
    """ "2..4" -> (2, 3, 4); "2,4" -> (2, 4); "3" -> (3,). Each between 1 and 8."""
    try:
        if ".." in text:
            lo, hi = (int(v) for v in text.split("..", 1))
            values = tuple(range(lo, hi + 1))
        else:
            values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        values = ()
    if not values or any(not 1 <= v <= 8 for v in values):
        raise FastvgError(
            f"--objects takes a range such as 2..4, a list such as 2,4 or one number from 1 to 8, got {text!r}."
        )
    return values


def _pct(x: object) -> str:
    return "-" if x is None else f"{100 * float(x):.1f}%"  # type: ignore[arg-type]


def markdown_table(rows: list[dict[str, object]]) -> str:
    """The figures of evaluate-scenes (SceneReport.as_dict()["rows"]) as a markdown table."""
    lines = [
        "| objects | scenes | proposals IoU >= 0.5 | true box named | centre in box | IoU >= 0.5 | "
        "detect precision | detect recall | pointed naming | single-object | single answered | single unchanged | "
        "left/right nearest / true (asked) | false locate (asked) | detect ms |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [str(r["objects"]), str(r["scenes"])]
        cells += [
            _pct(r[k])
            for k in (
                "proposal_recall",
                "true_box_named",
                "centre_in_box",
                "iou_50",
                "detect_precision",
                "detect_recall",
                "pointed_accuracy",
                "single_accuracy",
                "single_answered",
                "single_unchanged",
            )
        ]
        ms = float(r["detect_ms"])  # type: ignore[arg-type]
        cells += [
            f"{_pct(r['left_right'])} / {_pct(r.get('left_right_true'))} ({r['left_right_asked']})",
            f"{_pct(r['false_locate'])} ({r['false_locate_asked']})",
            f"{ms:.0f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def cmd_evaluate_scenes(args: argparse.Namespace) -> int:
    """Run the scenes and print a markdown table (or JSON)."""
    from fastvg.experiments.scenes import evaluate_scenes

    if args.scenes < 1:
        raise FastvgError("--scenes must be at least 1.")
    if args.shots < 1:
        raise FastvgError("--shots must be at least 1.")
    from fastvg.memory.imagefolder import scan_imagefolder

    root = dataset_folder(args.dataset)
    tree = scan_imagefolder(root)  # refused here in one line, before the encoder loads; read again by the scenes
    report = evaluate_scenes(
        root,
        objects=parse_objects(args.objects),
        scenes=args.scenes,
        shots=args.shots,
        seed=args.seed,
        encoder=args.encoder,
        head=args.head,
    )
    report_skipped(report.dataset, report.unusable, [*tree.left_out, *report.labels_left_out])
    if args.json:
        print(json.dumps(report.as_dict()))
        return 0
    print(
        f"{report.dataset}: {report.labels} labels taught from {report.shots} images each; encoder "
        f"{report.encoder}, head {report.head}, seed {report.seed}"
    )
    print()
    rows = [asdict(r) for r in report.rows]
    print(markdown_table(rows))
    print()
    print(pointed_tiers_line(rows))
    return 0


def pointed_tiers_line(rows: list[dict[str, object]]) -> str:
    """The pointed answers' precision per tier, one clause a number of objects: what each tier's wording promised
    ("This is" 95 %, "I think" 80 %) against what it kept."""
    from fastvg.experiments.simulate import NAMING

    parts = []
    for r in rows:
        tiers: dict[str, list[int]] = r.get("pointed_tiers") or {}  # type: ignore[assignment]
        said = ", ".join(f"{t} {tiers[t][1]}/{tiers[t][0]}" for t in NAMING if t in tiers)
        parts.append(f"{r['objects']} objects: {said or 'none named'}")
    return "pointed answers named right / said, by tier: " + "; ".join(parts)
