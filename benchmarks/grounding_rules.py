"""The decisions grounding could take on regions, compared on the same crops (docs/grounding.md, *Rules compared*).

    python benchmarks/grounding_rules.py ../shared/datasets/sota --scenes 20
    python benchmarks/grounding_rules.py /tmp/sets/sota-cast --scenes 20 --json

Teaches every label from its first 5 images, composes scenes as ``fastvg
evaluate-scenes`` does (2 to 4 objects, ``--scenes`` of each, seed 0), encodes
each scene's proposals once (tight boxes, and the same boxes made square), then
scores them under each rule:

- *tiers*: the fixed bounds (``config.tier_of`` on the head's scores, the rule
  before), the memory's frame model applied to crops, or its region model
  (``fewshot/regions.py``) with the examples viewed at 80, 112 (the agent's)
  or 160 pixels;
- *locate*: a region counts for X when X's own tier is at least "unsure" (the
  agent's before presence offsets), the same with X's score moved by its
  presence offset (``fewshot/regions.py``, the agent's now), or only when X
  is ranked first there or at least "likely", or
  always (the region where X scores highest, whether X is there or not: the
  ceiling of any presence test on these crops).

Figures, all objects pooled: centre in box of locate's best box; false locate
(a label not in the scene located anyway, every taught label asked); detect
precision / recall with the agent's rule ("likely" or one best guess) and with
every region named at least "unsure"; pointed naming (a random point in each
object's central half). SOTA: José Miguel Cano Santín (2019), CC BY 4.0.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from fastvg.agent import Agent
from fastvg.config import DialogueSettings, capped_tier, tier_of
from fastvg.experiments.datasets import imagefolder_paths
from fastvg.experiments.scenes import central_point, draw_scene, teach_first_shots
from fastvg.fewshot.base import create_head
from fastvg.fewshot.calibration import ConfidenceModel, fit_confidence
from fastvg.fewshot.regions import calibration_rows, label_offsets, region_view, shifted
from fastvg.grounding.detector import TIER_RANK, Scan, crop, suppress
from fastvg.grounding.proposals import covers_several, propose
from fastvg.grounding.types import Box, Detection, contains
from fastvg.memory.labels import normalise_label
from fastvg.vision.preprocess import MIN_SIDE

SHOTS = 5


def square(box: Box, w: int, h: int) -> Box:
    """The box grown to a square around its centre (clipped to the frame)."""
    x0, y0, x1, y1 = box
    s = max(x1 - x0, y1 - y0)
    nx = int(max(0, min(w - s, (x0 + x1) / 2 - s / 2)))
    ny = int(max(0, min(h - s, (y0 + y1) / 2 - s / 2)))
    return nx, ny, min(w, nx + s), min(h, ny + s)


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
    settings = DialogueSettings()
    with tempfile.TemporaryDirectory() as tmp, Agent.open(Path(tmp) / "m") as agent:
        pool = teach_first_shots(agent, paths, SHOTS)
        enc, view = agent.encoder, agent.model
        x, ys, ids = np.asarray(view.support), list(view.support_labels), list(view.ids)
        head = view.head
        assert head is not None
        classes = np.asarray(view.classes)

        def make_head():
            return create_head(agent.settings.head, seed=agent.settings.seed)

        rows = calibration_rows(ys, ids)
        images = {i: agent.memory.load_image(agent.memory.get(i)) for i in (ids[r] for r in rows)}  # type: ignore[arg-type]

        offsets: dict[str, float] = {}

        def region_model(side: int) -> ConfidenceModel:
            views = enc.encode([region_view(images[ids[r]], side) for r in rows])
            model = fit_confidence(
                make_head, x[rows], [ys[r] for r in rows], settings, seed=agent.settings.seed, query_features=views
            )
            if side == 112:  # the agent's: its presence offsets too
                offsets.update(label_offsets(make_head, x[rows], [ys[r] for r in rows], views, model))
            return model

        models: dict[str, ConfidenceModel | None] = {
            "fixed bounds": None,
            "frame model": view.confidence,
            "region 80": region_model(80),
            "region 112": region_model(112),
            "region 160": region_model(160),
        }
        scenes = []
        for n in (2, 3, 4):
            for _ in range(args.scenes):
                sc, _ = draw_scene(pool, names, n, rng)
                h, w = sc.image.shape[:2]
                boxes = [b for b in propose(sc.image) if b[2] - b[0] >= MIN_SIDE and b[3] - b[1] >= MIN_SIDE]
                feats = {
                    kind: np.concatenate([enc.encode([crop(sc.image, f(b))]) for b in boxes])
                    if boxes
                    else np.zeros((0, enc.dim), dtype=np.float32)
                    for kind, f in (("tight", lambda b: b), ("square", lambda b, w=w, h=h: square(b, w, h)))
                }
                points = [central_point(o.box, rng) for o in sc.objects]
                scenes.append((sc, boxes, feats, points))

        configs = [
            ("fixed bounds", "tight", "own tier"),
            ("frame model", "tight", "own tier"),
            ("region 112", "tight", "own tier"),
            ("region 112", "square", "own tier"),
            ("region 80", "tight", "own tier"),
            ("region 160", "tight", "own tier"),
            ("region 112", "tight", "own tier, offsets"),
            ("region 112", "tight", "first or likely"),
            ("region 112", "tight", "always (no test)"),
        ]
        out = []
        for model_name, kind, rule in configs:
            model = models[model_name]
            out.append(
                {"tiers": model_name, "crops": kind, "locate": rule}
                | measure(agent, scenes, classes, head, model, kind, rule, settings, offsets)
            )
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        f"{args.dataset}: {len(labels)} labels, {SHOTS} shots, {3 * args.scenes} scenes of 2 to 4 objects, seed {args.seed}"
    )
    print()
    cols = [
        "centre_in_box",
        "false_locate",
        "detect_precision",
        "detect_recall",
        "named_precision",
        "named_recall",
        "pointed",
    ]
    print("| tiers | crops | locate counts X when | " + " | ".join(c.replace("_", " ") for c in cols) + " |")
    print("|---|---|---|" + "---|" * len(cols))
    for r in out:
        print(
            f"| {r['tiers']} | {r['crops']} | {r['locate']} | " + " | ".join(f"{100 * r[c]:.1f}%" for c in cols) + " |"
        )
    return 0


def measure(agent, scenes, classes, head, model, kind, rule, settings, offsets) -> dict[str, float]:
    def scorer(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = head.predict_proba(f)
        return (p if model is None else model.confidence(p)), classes

    def tier(label: str, score: float) -> str:
        t = tier_of(score, settings) if model is None else model.tier(score)
        return capped_tier(t, SHOTS, settings)  # every label taught SHOTS times

    t = dict(obj=0, inbox=0, fl=0, fln=0, det=0, det_ok=0, nam=0, nam_ok=0, pt=0)
    for sc, boxes, feats, points in scenes:
        presence = (lambda lbl, s: shifted(s, offsets.get(lbl, 0.0))) if rule.endswith("offsets") else None
        scan = Scan(sc.image, agent.encoder, scorer, tier, encoded=(boxes, feats[kind]), presence=presence)
        truth = {o.label: o.box for o in sc.objects}
        for found, key_n, key_ok in (
            (scan.detect(), "det", "det_ok"),
            (suppress(scan._named_proposals()), "nam", "nam_ok"),
        ):
            t[key_n] += len(found)
            t[key_ok] += matches(found, sc.objects)
        for lbl in classes:
            best = locate(scan, str(lbl), rule)[:1]
            if lbl in truth:
                t["obj"] += 1
                t["inbox"] += bool(best) and contains(truth[lbl], *best[0].centre)
            else:
                t["fln"] += 1
                t["fl"] += bool(best)
        for o, (px, py) in zip(sc.objects, points):
            t["pt"] += scan.region_at(px, py).label == o.label
    k = max(t["obj"], 1)
    return {
        "centre_in_box": t["inbox"] / k,
        "false_locate": t["fl"] / max(t["fln"], 1),
        "detect_precision": t["det_ok"] / max(t["det"], 1),
        "detect_recall": t["det_ok"] / k,
        "named_precision": t["nam_ok"] / max(t["nam"], 1),
        "named_recall": t["nam_ok"] / k,
        "pointed": t["pt"] / k,
    }


def locate(scan: Scan, label: str, rule: str) -> list[Detection]:
    """The agent's locate, or with the stricter rule: X ranked first on the region or at least "likely" there."""
    if rule.startswith("own tier"):
        return scan.locate(label)
    if rule == "always (no test)":  # the region where X scores highest, whether X is there or not: the ceiling
        j = int(np.flatnonzero(np.asarray(scan.classes) == label)[0]) if scan.boxes else -1
        every = [
            Detection(label, float(scan.scores[i, j]), b, "unsure")
            for i, b in enumerate(scan.boxes)
            if not covers_several(b, scan.boxes)
        ]
        return sorted(every, key=lambda d: -d.score)
    where = np.flatnonzero(np.asarray(scan.classes) == label)
    if not where.size or not scan.boxes:
        return []
    j = int(where[0])
    found = []
    for i, b in enumerate(scan.boxes):
        s = float(scan.scores[i, j])
        t = scan.tier(label, s)
        if TIER_RANK[t] >= TIER_RANK["likely"] or (TIER_RANK[t] >= 1 and int(scan.scores[i].argmax()) == j):
            found.append(Detection(label, s, b, t))
    return suppress(found)


def matches(found: list[Detection], objects) -> int:
    used: set[int] = set()
    right = 0
    for d in found:
        for i, o in enumerate(objects):
            if i not in used and o.label == d.label and contains(o.box, *d.centre):
                used.add(i)
                right += 1
                break
    return right


if __name__ == "__main__":
    raise SystemExit(main())
