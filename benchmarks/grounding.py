"""Speed of grounding: `agent.detect` on a 640 x 480 scene against one encode of a frame, in one run.

    python benchmarks/grounding.py                 # SOTA scenes, 20 labels taught, 30 scenes
    python benchmarks/grounding.py --scenes 60 --json

The machine's load drifts (it is shared), so the figure that travels is the
ratio: detect time / time of one ``encoder.encode([frame])`` of one 224 x 224
frame, both medians over the same run, interleaved. The load average
(``os.getloadavg``) is printed beside it. The parts are timed too: the
proposals alone, and the batch of candidate crops.

SOTA (the object images of the scenes) is by José Miguel Cano Santín (2019), CC BY 4.0.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "datasets"
                                                 / "sota"), help="ImageFolder tree of object images (default SOTA)")
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--objects", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    from fastvg.agent import Agent
    from fastvg.experiments.datasets import imagefolder_paths
    from fastvg.experiments.scenes import compose_scene
    from fastvg.grounding.proposals import propose
    from fastvg.vision.preprocess import load_image

    paths = imagefolder_paths(args.dataset)
    labels = sorted(paths)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp, Agent.open(Path(tmp) / "m") as agent:
        for lbl in labels:
            for p in paths[lbl][:5]:
                agent.learn(lbl, load_image(p))
        single = load_image(paths[labels[0]][5])
        agent.encoder.encode([single])  # warm
        load_before = os.getloadavg()[0]
        detect_ms, encode_ms, propose_ms, found = [], [], [], []
        for _ in range(args.scenes):
            chosen = rng.choice(len(labels), size=args.objects, replace=False)
            items = [(labels[c], load_image(paths[labels[c]][int(rng.integers(5, len(paths[labels[c]])))]), "")
                     for c in chosen]
            scene = compose_scene(items, rng).image
            t0 = time.perf_counter()
            agent.encoder.encode([single])
            t1 = time.perf_counter()
            found.append(len(agent.detect(scene)))
            t2 = time.perf_counter()
            propose(scene)
            t3 = time.perf_counter()
            encode_ms.append(1000 * (t1 - t0))
            detect_ms.append(1000 * (t2 - t1))
            propose_ms.append(1000 * (t3 - t2))
        load_after = os.getloadavg()[0]
    enc, det, prop = statistics.median(encode_ms), statistics.median(detect_ms), statistics.median(propose_ms)
    out = {"scenes": args.scenes, "objects": args.objects, "frame": [640, 480], "encoder": agent.encoder.name,
           "backend": getattr(agent.encoder, "backend", "?"), "encode_ms": enc, "detect_ms": det,
           "propose_ms": prop, "detect_over_encode": det / enc, "detections_per_scene": statistics.mean(found),
           "load_average": [load_before, load_after], "cores": os.cpu_count()}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{args.scenes} scenes of {args.objects} objects, 640 x 480, {out['encoder']} ({out['backend']}), "
              f"{out['cores']} cores, load average {load_before:.1f} -> {load_after:.1f}")
        print(f"one encode (224 x 224): {enc:.1f} ms; proposals: {prop:.1f} ms; detect: {det:.1f} ms "
              f"= {det / enc:.1f} encodes; {out['detections_per_scene']:.1f} detections per scene")
    return 0


if __name__ == "__main__":
    sys.exit(main())
