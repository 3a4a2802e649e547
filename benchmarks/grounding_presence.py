"""What tells a present X from an absent one: presence scores and crop views compared (docs/grounding.md).

    python benchmarks/grounding_presence.py ../shared/datasets/sota --scenes 20
    python benchmarks/grounding_presence.py /tmp/sets/shelf --scenes 20 --json

Teaches every label from its first 5 images and composes scenes as ``fastvg
evaluate-scenes`` does (2 to 4 objects, ``--scenes`` of each, seed 0). Each
scene's proposals are encoded three ways: the tight crop, its mirror image, and
the box padded by 12 % of its size on each side with the frame's own pixels.
For every taught label X, its *presence score* is the highest over the
scene's regions (groups left out) of:

- *own score*: X's region confidence (the agent's rule before presence offsets);
- *presence offset*: the same moved by X's offset (``fewshot/regions.py``, the agent's rule);
- *margin*: X's confidence minus the best other label's on that region;
- *contrast*: X's confidence minus X's on the frame's next best region;
- *mirror averaged* / *padded*: the own score on the head's scores averaged
  with the mirror crop's, or on the padded crop.

Figures, all objects pooled: centre in box of the region where X scores
highest (*ceiling*: X located always), and, at three false-locate rates, the
share of objects located with the box centre in the true box when the score's
threshold lets that share of absent labels through (the threshold is chosen
here, on the scenes, only to compare scores at equal false locates; no rule
uses it). *at unsure*: the agent's operating point (confidence at least
"unsure"), for the scores that are confidences. Then naming: the true box's
crop and the pointed region (a random point in each object's central half)
named right with tight, mirror-averaged and padded crops; and the labels the false locates fall
on (own score, at "unsure").
SOTA: José Miguel Cano Santín (2019), CC BY 4.0.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from fastvg.agent import Agent
from fastvg.experiments.datasets import imagefolder_paths
from fastvg.experiments.scenes import central_point, draw_scene, teach_first_shots
from fastvg.grounding.detector import Scan, crop
from fastvg.grounding.proposals import covers_several, propose
from fastvg.grounding.types import Box, contains
from fastvg.memory.labels import normalise_label
from fastvg.vision.preprocess import MIN_SIDE

SHOTS = 5
PAD = 0.12
RATES = (0.05, 0.10, 0.15)


def padded(box: Box, w: int, h: int, share: float = PAD) -> Box:
    """The box grown by share of its width and height on each side (clipped to the frame)."""
    x0, y0, x1, y1 = box
    dx, dy = int((x1 - x0) * share), int((y1 - y0) * share)
    return max(0, x0 - dx), max(0, y0 - dy), min(w, x1 + dx), min(h, y1 + dy)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--scenes", type=int, default=20, help="scenes of each number of objects (2, 3, 4)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    paths = {k: v for k, v in imagefolder_paths(args.dataset).items() if len(v) > SHOTS}
    labels = sorted(paths)
    names = {lbl: normalise_label(lbl) for lbl in labels}
    rng = np.random.default_rng(args.seed)
    with tempfile.TemporaryDirectory() as tmp, Agent.open(Path(tmp) / "m") as agent:
        pool = teach_first_shots(agent, paths, SHOTS)
        model = agent.region_model  # the agent's region model, and its presence offsets with it
        head = agent.model.head
        assert head is not None
        classes = np.asarray(head.classes_).astype(str)
        enc = agent.encoder

        def feats(crops: list[np.ndarray]) -> np.ndarray:
            return np.concatenate([enc.encode([c]) for c in crops]) if crops else np.zeros((0, enc.dim), np.float32)

        scenes = []
        for n in (2, 3, 4):
            for _ in range(args.scenes):
                sc, _ = draw_scene(pool, names, n, rng)
                h, w = sc.image.shape[:2]
                boxes = [b for b in propose(sc.image) if b[2] - b[0] >= MIN_SIDE and b[3] - b[1] >= MIN_SIDE]
                tight = [crop(sc.image, b) for b in boxes]
                truth = [crop(sc.image, o.box) for o in sc.objects]
                views = {
                    "tight": (feats(tight), feats(truth)),
                    "mirror": (feats([c[:, ::-1] for c in tight]), feats([c[:, ::-1] for c in truth])),
                    "padded": (feats([crop(sc.image, padded(b, w, h)) for b in boxes]), feats(truth)),
                }
                points = [central_point(o.box, rng) for o in sc.objects]
                proba = {k: (head.predict_proba(v[0]), head.predict_proba(v[1])) for k, v in views.items()}
                proba["mirror averaged"] = tuple(  # type: ignore[assignment]
                    (a + b) / 2 for a, b in zip(proba["tight"], proba["mirror"])
                )
                scenes.append((sc, boxes, proba, points))

        def conf(p: np.ndarray) -> np.ndarray:
            return model.confidence(p) if p.shape[0] else np.zeros((0, len(classes)), np.float32)

        def presence(c: np.ndarray) -> np.ndarray:
            return np.column_stack([agent._regions.presence(str(x), c[:, j]) for j, x in enumerate(classes)])

        def margin(c: np.ndarray) -> np.ndarray:
            top2 = np.sort(c, axis=1)[:, -2:]
            return c - np.where(c >= top2[:, 1:], top2[:, :1], top2[:, 1:])

        scores = {
            "own score": ("tight", lambda c: c, True),
            "presence offset": ("tight", presence, True),
            "margin": ("tight", margin, False),
            "mirror averaged": ("mirror averaged", lambda c: c, True),
            "padded": ("padded", lambda c: c, True),
        }
        rows = []
        for name, (view, f, is_conf) in scores.items():
            present, right, value = [], [], []
            for sc, boxes, proba, _ in scenes:
                keep = [i for i, b in enumerate(boxes) if not covers_several(b, boxes)]
                where = {o.label: o.box for o in sc.objects}
                if not keep:
                    present += [x in where for x in classes]
                    right += [False] * len(classes)
                    value += [-np.inf] * len(classes)
                    continue
                s = f(conf(proba[view][0]))[keep]
                for j, x in enumerate(classes):
                    i = int(s[:, j].argmax())
                    b = boxes[keep[i]]
                    present.append(x in where)
                    right.append(x in where and contains(where[x], (b[0] + b[2]) / 2, (b[1] + b[3]) / 2))
                    value.append(float(s[i, j]))
            rows.append(_figures(name, np.array(present), np.array(right), np.array(value), model.unsure_at, is_conf))
            if name == "own score":  # which labels the false locates fall on, at the agent's operating point
                asked = np.array([str(x) for _ in scenes for x in classes])
                wrong = (~np.array(present)) & (np.array(value) >= model.unsure_at)
                by_label = {
                    str(x): (int(wrong[asked == x].sum()), int((~np.array(present))[asked == x].sum())) for x in classes
                }
        naming = {}
        for view in ("tight", "mirror averaged", "padded"):
            tb = pt = k = 0
            for sc, boxes, proba, points in scenes:
                ct = conf(proba[view][1])
                tb += sum(classes[int(ct[i].argmax())] == o.label for i, o in enumerate(sc.objects))
                k += len(sc.objects)
                if not boxes:
                    continue
                c = conf(proba[view][0])

                def scorer(rows_: np.ndarray, c=c) -> tuple[np.ndarray, np.ndarray]:
                    return c[rows_[:, 0].astype(int)], classes

                scan = Scan(
                    sc.image,
                    enc,
                    scorer,
                    agent._tier,
                    encoded=(boxes, np.arange(len(boxes), dtype=np.float32)[:, None]),
                )
                for o, (px, py) in zip(sc.objects, points):
                    if any(contains(b, px, py) for b in boxes):  # else windows would be encoded: counted wrong
                        pt += scan.region_at(px, py).label == o.label
            naming[view] = {"true_box_named": tb / k, "pointed": pt / k}
    out = {
        "dataset": args.dataset,
        "labels": len(labels),
        "scenes": 3 * args.scenes,
        "presence": rows,
        "false_locates_by_label": by_label,
        "naming": naming,
    }
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{args.dataset}: {len(labels)} labels, {SHOTS} shots, {3 * args.scenes} scenes of 2 to 4 objects")
    print()
    print("| presence score | ceiling | " + " | ".join(f"at {100 * r:.0f}% false" for r in RATES) + " | at unsure |")
    print("|---|---|" + "---|" * (len(RATES) + 1))
    for r in rows:
        at = r["at_unsure"]
        unsure = f"{100 * at[0]:.1f}% ({100 * at[1]:.1f}% false)" if at else "-"
        print(
            f"| {r['score']} | {100 * r['ceiling']:.1f}% | "
            + " | ".join(f"{100 * v:.1f}%" for v in r["at_rate"])
            + f" | {unsure} |"
        )
    total = sum(w for w, _ in by_label.values())
    worst = sorted(by_label.items(), key=lambda kv: -kv[1][0])[:4]
    print()
    print(
        f"false locates at unsure (own score): {total}; the four labels with most: "
        + ", ".join(f"{lbl} {w} of {n} asked" for lbl, (w, n) in worst)
        + f" ({sum(w for _, (w, _) in worst)} of {total})"
    )
    print()
    print("| crops | true box named | pointed |")
    print("|---|---|---|")
    for view, v in naming.items():
        print(f"| {view} | {100 * v['true_box_named']:.1f}% | {100 * v['pointed']:.1f}% |")
    return 0


def _figures(
    name: str, present: np.ndarray, right: np.ndarray, value: np.ndarray, unsure_at: float, is_conf: bool
) -> dict[str, object]:
    absent = value[~present]
    at_rate = []
    for r in RATES:
        t = np.quantile(absent, 1 - r) if absent.size else np.inf
        at_rate.append(float((right & (value > t))[present].mean()))
    at_unsure = None
    if is_conf:
        at_unsure = (float((right & (value >= unsure_at))[present].mean()), float((absent >= unsure_at).mean()))
    return {"score": name, "ceiling": float(right[present].mean()), "at_rate": at_rate, "at_unsure": at_unsure}


if __name__ == "__main__":
    raise SystemExit(main())
