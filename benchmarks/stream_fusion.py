"""Evidence from the stream: a replayed camera stream recognised frame by frame, alone and fused (vision.stream).

    python benchmarks/stream_fusion.py                                   # SOTA and the made sets, K = 1 and 5
    python benchmarks/stream_fusion.py --sets ../shared/datasets/sota --shots 5 --episodes 5

For each ImageFolder tree (features of config.DEFAULT_ENCODER through the
data-set feature cache, fastvg.experiments.datasets, so a rerun encodes
nothing) and each K: per episode (seeded), 20 labels (all, where a tree has
fewer), K random frames of each taught (the memory: a prototype head, as the
agent's default, and the gate of fastvg.vision.stream fitted on them), then a
stream that shows the objects in random order, each for ``--visit`` frames
taken in file order from its frames not taught (a random window of them), one
frame every ``--interval`` seconds. Every frame is recognised alone and fused
(FrameTrack: up to 3 frames of the last 2 s the gate admits), and, for
comparison, fused without a gate (the last 3 frames, whatever they show:
what a swap costs without one) and by an oracle (up to 2 earlier frames of
the same visit: the most fusion can give). Reported per frame: accuracy, the
accuracy on the first frame after a switch (the swap: the old object must not
be dragged in), the share of frames fused and, at switches, the share fused
with the old object. K = 1 memories have no label with 2 examples, so the
agent's gate fuses nothing there; the ``gate, no same-label check`` rows show
what a gate on the different-label pairs alone would give.

SOTA's frames of an object were taken one after the other (a turn on the
table, then other places), so a window of them in file order is what a camera
saw; the made sets (benchmarks/photo_sets.py) keep SOTA's order; Omniglot's
"frames" of a character are drawings by different people, an adversarial
stream. SOTA: José Miguel Cano Santín 2019, CC BY 4.0.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from fastvg.config import DEFAULT_ENCODER, TIERS
from fastvg.experiments.datasets import load_imagefolder
from fastvg.fewshot.base import create_head
from fastvg.fewshot.calibration import fit_confidence
from fastvg.fewshot.evaluation import mean_ci95
from fastvg.vision.stream import ADMIT_RATE, TRACK_FRAMES, FrameTrack, SameObjectGate

SETS = "/work/shared/datasets/sota,/tmp/sets/sota-cast,/tmp/sets/table,/tmp/sets/omniglot-eval,/tmp/sets/turntable"
#: The ways of fusing compared, in the order of the table.
MODES = ("single", "gate", "gate, no same-label check", "no gate", "oracle")


def episode(
    feats: dict[str, np.ndarray],
    shots: int,
    visit: int,
    interval: float,
    rng: np.random.Generator,
    ways: int,
    rate: float = ADMIT_RATE,
    tiers: bool = False,
) -> dict[str, dict[str, list[float]]]:
    """One memory and one stream: per mode, per-frame rightness, rightness at switches, fused, fused at switches
    (and with tiers, per tier "sure" / "likely": rightness of the frames the memory's confidence model answers so)."""
    labels = sorted(feats)
    chosen = sorted(rng.choice(labels, size=min(ways, len(labels)), replace=False).tolist())
    support, support_labels, visits = [], [], []
    for lbl in chosen:
        n = feats[lbl].shape[0]
        taught = set(rng.choice(n, size=shots, replace=False).tolist())
        rest = [i for i in range(n) if i not in taught]  # file order
        start = int(rng.integers(0, max(1, len(rest) - visit + 1)))
        visits.append((lbl, [feats[lbl][i] for i in rest[start : start + visit]]))
        support += [feats[lbl][i] for i in sorted(taught)]
        support_labels += [lbl] * shots
    x = np.stack(support)
    head = create_head("prototype").fit(x, support_labels)
    classes = np.asarray(head.classes_)
    confidence = fit_confidence(lambda: create_head("prototype"), x, support_labels) if tiers else None
    gates = {
        "gate": SameObjectGate.from_examples(x, support_labels, rate),
        "gate, no same-label check": SameObjectGate.from_examples(x, support_labels, rate, check_same=False),
    }
    order = rng.permutation(len(visits))
    out = {m: {"right": [], "switch_right": [], "fused": [], "switch_fused": []} for m in MODES}
    tracks = {m: FrameTrack() for m in gates}
    recent: list[np.ndarray] = []  # the no-gate mode's last frames, whatever they show
    t = 0.0
    for v, k in enumerate(order):
        lbl, frames = visits[k]
        for i, f in enumerate(frames):
            recent = [*recent, f][-TRACK_FRAMES:]
            rows = {"single": (f, 1), "no gate": (np.mean(recent, axis=0), len(recent))}
            same_visit = frames[max(0, i - TRACK_FRAMES + 1) : i + 1]
            rows["oracle"] = (np.mean(same_visit, axis=0), len(same_visit))
            for m, gate in gates.items():
                fused = tracks[m].add(f, gate, at=t)
                rows[m] = (fused.features, fused.frames)
            proba = head.predict_proba(np.stack([rows[m][0] for m in MODES]))
            names = classes[np.argmax(proba, axis=1)]
            conf = confidence.confidence(proba).max(axis=1) if confidence is not None else None
            for k, (m, name) in enumerate(zip(MODES, names)):
                right, fused_n = float(name == lbl), float(rows[m][1] > 1)
                if conf is not None:
                    tier = confidence.tier(float(conf[k]))  # type: ignore[union-attr]
                    out[m].setdefault(tier, []).append(right)
                out[m]["right"].append(right)
                out[m]["fused"].append(fused_n)
                if i == 0 and v > 0:  # the first frame after a switch of objects
                    out[m]["switch_right"].append(right)
                    out[m]["switch_fused"].append(fused_n)
            t += interval
    return out


def run_set(root: str, shots: int, args: argparse.Namespace) -> dict[str, dict[str, float]]:
    data = load_imagefolder(root, args.encoder)
    rng = np.random.default_rng(args.seed)
    per_episode: dict[str, dict[str, list[float]]] = {m: {} for m in MODES}
    pooled: dict[str, dict[str, list[float]]] = {m: {} for m in MODES}  # the tiers' answers over all episodes
    for _ in range(args.episodes):
        ep = episode(data.features, shots, args.visit, args.interval, rng, args.ways, args.rate, args.tiers)
        for m in MODES:
            for key, values in ep[m].items():
                if key in TIERS:
                    pooled[m].setdefault(key, []).extend(values)
                    continue
                per_episode[m].setdefault(key, []).append(float(np.mean(values)) if values else float("nan"))
    table: dict[str, dict[str, float]] = {}
    for m in MODES:
        row = {}
        for key, values in per_episode[m].items():
            mean, ci = mean_ci95(np.array(values))
            row[key], row[key + "_ci95"] = mean, ci
        frames = sum(len(v) for v in pooled[m].values())
        for tier, values in pooled[m].items():
            row[f"{tier}_right"], row[f"{tier}_share"] = float(np.mean(values)), len(values) / frames
        table[m] = row
    return table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sets", default=SETS, help="comma-separated ImageFolder trees")
    ap.add_argument("--shots", default="1,5", help="comma-separated K (examples taught per label)")
    ap.add_argument("--ways", type=int, default=20, help="labels per memory (default 20)")
    ap.add_argument("--visit", type=int, default=6, help="frames each object is shown for (default 6)")
    ap.add_argument("--interval", type=float, default=0.2, help="seconds between frames (default 0.2: 5 a second)")
    ap.add_argument("--episodes", type=int, default=50, help="memories and streams per set and K (default 50)")
    ap.add_argument("--rate", type=float, default=ADMIT_RATE, help=f"the gate's rate (default {ADMIT_RATE})")
    ap.add_argument(
        "--tiers",
        action="store_true",
        help="also fit the memory's confidence model (as the agent does) and report how often its "
        '"This is" and "I think" answers are right, alone and fused',
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--encoder", default=DEFAULT_ENCODER)
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    args = ap.parse_args()
    results = {}
    t0 = time.perf_counter()
    print(
        f"{args.encoder}, prototype head, {args.ways}-way, {args.episodes} episodes, visits of {args.visit} frames "
        f"{args.interval:g} s apart, rate {args.rate:g}; accuracy % (95% CI) per frame | "
        "at the first frame after a switch | frames fused % | switch frames fused %"
    )
    for root in args.sets.split(","):
        for shots in (int(k) for k in args.shots.split(",")):
            table = run_set(root, shots, args)
            results[f"{Path(root).name} | {shots}-shot"] = table
            for m in MODES:
                r = table[m]
                print(
                    f"{Path(root).name:14s} {shots}-shot  {m:27s} "
                    f"{100 * r['right']:5.1f} ({100 * r['right_ci95']:.1f}) "
                    f"| {100 * r['switch_right']:5.1f} ({100 * r['switch_right_ci95']:.1f}) "
                    f"| {100 * r['fused']:5.1f} | {100 * r['switch_fused']:5.1f}"
                    + "".join(
                        f" | {t} {100 * r[f'{t}_right']:5.1f}% right on {100 * r[f'{t}_share']:4.1f}%"
                        for t in ("sure", "likely")
                        if f"{t}_right" in r
                    ),
                    flush=True,
                )
    print(f"{time.perf_counter() - t0:.0f} s")
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
