"""What the per-memory view choice (fastvg.fewshot.views) sees on a simulate session's frames, and what it costs.

    python benchmarks/view_choice.py /tmp/sets/table ../shared/datasets/sota ...   # the choice per tree
    python benchmarks/view_choice.py --timing /tmp/sets/table                       # object view vs one encode
    python benchmarks/view_choice.py --simulate-in both /tmp/sets/table             # simulate, the view forced

For each ImageFolder tree: the frames `fastvg simulate DIR --seed 0` would show
(20 objects x 12, or 11 x 15 where a tree has fewer than 20 labels), encoded
whole and in their object view (through the data-set feature cache); the
examples each view names right leave-one-out and the view chosen, on all the
frames and on each label's first 5. --timing: one encode and the object view's
search (fastvg.fewshot.views.object_view) on the tree's first images resized to
640 x 480, in one run, with and without the search on a shrunk frame.
--simulate-in VIEW: `fastvg simulate DIR --objects 20 --turns-per-object 12 --seed S`
with the memory's choice replaced by VIEW from its third label on (a measurement of
what the choice could gain at most, not what the agent does).
Sets from benchmarks/photo_sets.py; SOTA: José Miguel Cano Santín 2019, CC BY 4.0.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from fastvg.config import default_cache_dir
from fastvg.experiments.simulate import choose_frames
from fastvg.fewshot import views
from fastvg.vision.cache import FeatureCache, encode_frames
from fastvg.vision.encoders import load_encoder
from fastvg.vision.preprocess import list_images, load_image


def choice(root: str, encoder, cache: FeatureCache) -> None:
    labels_in = [p for p in Path(root).iterdir() if p.is_dir()]
    objects, turns = (20, 12) if len(labels_in) >= 20 else (11, 15)
    chosen = choose_frames(root, objects, turns, np.random.default_rng(0))
    frames, labels = [], []
    for name, paths in chosen.items():
        for p in paths:
            frames.append(load_image(p))
            labels.append(name)
    fx = encode_frames(encoder, frames, cache)
    ox = encode_frames(encoder, [views.object_view(f) for f in frames], cache)
    for first in (None, 5):
        seen: dict[str, int] = {}
        rows = []
        for i, lbl in enumerate(labels):
            if first is None or seen.get(lbl, 0) < first:
                rows.append(i)
            seen[lbl] = seen.get(lbl, 0) + 1
        c = views.choose_view(fx[rows], ox[rows], [labels[i] for i in rows])
        right = " / ".join(str(dict(c.right).get(v, 0)) for v in views.VIEWS)
        print(
            f"{Path(root).name}: {'all' if first is None else f'first {first}'} ({c.scored} scored): "
            f"right frame / object / both {right}: {c.view} (p = {c.p_value:.2g})",
            flush=True,
        )


def timing(root: str, encoder) -> None:
    import cv2

    paths = [p for d in sorted(Path(root).iterdir()) if d.is_dir() for p in list_images(d)[:2]][:20]
    frames = [cv2.resize(load_image(p), (640, 480), interpolation=cv2.INTER_LINEAR) for p in paths]

    def timed(f) -> float:
        t = time.perf_counter()
        for x in frames:
            f(x)
        return 1000 * (time.perf_counter() - t) / len(frames)

    encoder.encode(frames[:1])
    views.object_view(frames[0])
    e = timed(lambda x: encoder.encode([x]))
    o = timed(views.object_view)
    side, views.SEARCH_SIDE = views.SEARCH_SIDE, 10**6
    full = timed(views.object_view)
    views.SEARCH_SIDE = side
    print(
        f"640 x 480 frames: one encode {e:.1f} ms; object view {o:.1f} ms ({o / e:.2f} encodes); "
        f"searched at full size {full:.1f} ms ({full / e:.2f} encodes)"
    )


def simulate_in(view: str, root: str, seed: int) -> None:
    import json

    import fastvg.agent
    from fastvg.experiments.simulate import simulate

    def forced(frame_x, object_x, labels, alpha=views.ALPHA):
        return views.ViewChoice(view, len(labels)) if len(set(labels)) >= 3 else views.FRAME

    fastvg.agent.choose_view = forced  # type: ignore[assignment]
    r = simulate(root, objects=20, turns_per_object=12, seed=seed)
    keys = ("named_right", "sure_precision", "sure_share", "novel_named_sure", "view_turns")
    print(json.dumps({"dataset": root, "seed": seed, **{k: r.as_dict()[k] for k in keys}}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("trees", nargs="+")
    ap.add_argument("--timing", action="store_true")
    ap.add_argument("--encoder", default="efficientnet-lite0")
    ap.add_argument("--simulate-in", choices=views.VIEWS, help="simulate on the first tree in this view")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.simulate_in:
        simulate_in(args.simulate_in, args.trees[0], args.seed)
        return
    encoder = load_encoder(args.encoder)
    if args.timing:
        timing(args.trees[0], encoder)
        return
    cache = FeatureCache(default_cache_dir() / "features.sqlite3")
    try:
        for root in args.trees:
            choice(root, encoder, cache)
    finally:
        cache.close()


if __name__ == "__main__":
    main()
