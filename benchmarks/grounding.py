"""Speed of grounding: `agent.detect` on a 640 x 480 scene against one encode of a frame, in one run.

    python benchmarks/grounding.py                 # SOTA scenes, 20 labels taught, 30 scenes
    python benchmarks/grounding.py --scenes 60 --json
    python benchmarks/grounding.py --dense         # the alternative measured: a dense feature map
    python benchmarks/grounding.py --chunks        # 8 crops encoded one by one, in twos, fours, or at once

The machine's load drifts (it is shared), so the figure that travels is the
ratio: detect time / time of one ``encoder.encode([frame])`` of one 224 x 224
frame, both medians over the same run, interleaved. The load average
(``os.getloadavg``) is printed beside it. The proposals are timed alone too.

``--dense`` times the approach not taken: EfficientNet-Lite0's last feature
map of the whole 640 x 480 frame (torch, ``extract_features``; 20 x 15 cells
of 1280), against the same network on one 224 x 224 frame.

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
    shared = Path(os.environ.get("FASTVG_SHARED", Path(__file__).resolve().parents[1].parent / "shared"))
    parser.add_argument(
        "--dataset",
        default=str(shared / "datasets" / "sota"),
        help="ImageFolder tree of object images (default SOTA under $FASTVG_SHARED)",
    )
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--objects", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--dense", action="store_true", help="time the dense feature map instead")
    parser.add_argument("--chunks", action="store_true", help="time 8 crops encoded in chunks of 1, 2, 4, 8")
    args = parser.parse_args(argv)
    if args.dense:
        return dense(args)
    if args.chunks:
        return chunks(args)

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
        # the first look at a frame fits the memory's region model (one encode per calibration example, once)
        t_fit = time.perf_counter()
        agent.detect(np.full((480, 640, 3), 128, dtype=np.uint8))
        region_fit_ms = 1000 * (time.perf_counter() - t_fit)
        load_before = os.getloadavg()[0]
        detect_ms, encode_ms, propose_ms, found = [], [], [], []
        for _ in range(args.scenes):
            chosen = rng.choice(len(labels), size=args.objects, replace=False)
            items = [
                (labels[c], load_image(paths[labels[c]][int(rng.integers(5, len(paths[labels[c]])))]), "")
                for c in chosen
            ]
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
        # one more example: the next look at a frame refits the region model (one view encoded, the fit)
        agent.learn(labels[0], load_image(paths[labels[0]][5]))
        t_refit = time.perf_counter()
        agent.detect(np.full((480, 640, 3), 128, dtype=np.uint8))
        region_refit_ms = 1000 * (time.perf_counter() - t_refit)
        load_after = os.getloadavg()[0]
    enc, det, prop = statistics.median(encode_ms), statistics.median(detect_ms), statistics.median(propose_ms)
    out = {
        "scenes": args.scenes,
        "objects": args.objects,
        "frame": [640, 480],
        "encoder": agent.encoder.name,
        "backend": getattr(agent.encoder, "backend", "?"),
        "encode_ms": enc,
        "detect_ms": det,
        "propose_ms": prop,
        "detect_over_encode": det / enc,
        "detections_per_scene": statistics.mean(found),
        "region_model_fit_ms": region_fit_ms,
        "region_model_refit_ms": region_refit_ms,
        "load_average": [load_before, load_after],
        "cores": os.cpu_count(),
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"{args.scenes} scenes of {args.objects} objects, 640 x 480, {out['encoder']} ({out['backend']}), "
            f"{out['cores']} cores, load average {load_before:.1f} -> {load_after:.1f}"
        )
        print(
            f"one encode (224 x 224): {enc:.1f} ms; proposals: {prop:.1f} ms; detect: {det:.1f} ms "
            f"= {det / enc:.1f} encodes; {out['detections_per_scene']:.1f} detections per scene; "
            f"the region model fitted once before: {region_fit_ms:.0f} ms; refitted after one more example "
            f"(a detect of a blank frame, its one encode included): {region_refit_ms:.0f} ms"
        )
    return 0


def chunks(args: argparse.Namespace) -> int:
    """Median ms to encode 8 crops (150 x 170) in chunks of 1, 2, 4 and 8, interleaved."""
    from fastvg.vision.encoders import load_encoder

    enc = load_encoder("efficientnet-lite0")
    rng = np.random.default_rng(0)
    crops = [rng.integers(0, 256, (150, 170, 3), dtype=np.uint8) for _ in range(8)]
    enc.encode(crops)
    times: dict[int, list[float]] = {1: [], 2: [], 4: [], 8: []}
    load_before = os.getloadavg()[0]
    for _ in range(max(5, args.scenes // 3)):
        for k, ts in times.items():
            t0 = time.perf_counter()
            for i in range(0, 8, k):
                enc.encode(crops[i : i + k])
            ts.append(1000 * (time.perf_counter() - t0))
    out = {f"chunk_{k}_ms": statistics.median(ts) for k, ts in times.items()}
    out.update(backend=getattr(enc, "backend", "?"), load_average=[load_before, os.getloadavg()[0]])
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"8 crops, {out['backend']}, load average {load_before:.1f}: "
            + ", ".join(f"chunks of {k}: {statistics.median(ts):.0f} ms" for k, ts in times.items())
        )
    return 0


def dense(args: argparse.Namespace) -> int:
    """Median ms of the 640 x 480 feature map and of one 224 x 224 forward, torch, interleaved."""
    import torch

    from fastvg.vision.encoders import load_encoder

    enc = load_encoder("efficientnet-lite0", backend="torch")
    model = enc._model  # the network itself: encode() would resize the frame to 224 x 224
    big, small = torch.zeros(1, 3, 480, 640), torch.zeros(1, 3, 224, 224)
    load_before = os.getloadavg()[0]
    t_big, t_small = [], []
    with torch.inference_mode():
        model.extract_features(big)
        model.extract_features(small)
        for _ in range(max(5, args.scenes // 3)):
            t0 = time.perf_counter()
            model.extract_features(small)
            t1 = time.perf_counter()
            shape = tuple(model.extract_features(big).shape)
            t2 = time.perf_counter()
            t_small.append(1000 * (t1 - t0))
            t_big.append(1000 * (t2 - t1))
    b, s = statistics.median(t_big), statistics.median(t_small)
    out = {
        "feature_map": list(shape),
        "dense_ms": b,
        "encode_224_ms": s,
        "dense_over_encode": b / s,
        "load_average": [load_before, os.getloadavg()[0]],
        "cores": os.cpu_count(),
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"torch, {out['cores']} cores, load average {load_before:.1f}: feature map {shape} of 640 x 480 "
            f"in {b:.0f} ms; 224 x 224 in {s:.0f} ms: {b / s:.1f} encodes"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
