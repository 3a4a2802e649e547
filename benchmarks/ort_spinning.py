"""Does ONNX Runtime's thread spinning help or hurt fastvg on this machine?

    python benchmarks/ort_spinning.py              # 3 rounds, each setting in a fresh process
    python benchmarks/ort_spinning.py --rounds 5 --json

ONNX Runtime's intra-op threads busy-wait for a while after each run by
default. On a 2-core machine they then compete with whatever follows an
encode: in fastvg, the match of the frame against every learned label
(a (labels, 1280) float32 matrix product that wants both cores). For each
setting of ``spinning`` (OnnxEfficientNetLite's option, off by default), in
a fresh process per round so that one session's threads cannot disturb the
other's, it measures on real SOTA images (José Miguel Cano Santín, 2019,
CC BY 4.0), median of the repeats:

- ``encode_single_ms``: one frame;
- ``encode_batch32_ms_per_image``: a batch of 32, per image;
- ``match_after_encode_ms``: the product of one feature row with a
  10,000 x 1280 matrix (perturbed copies of real SOTA features), right after
  a one-frame encode, as in a camera loop;
- ``encode_then_match_ms``: both together.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("FASTVG_PROGRESS", "0")

LABELS = 10000
REPEATS = 40


def measure(spinning: bool, sota: Path) -> dict[str, float]:
    """The four figures for one setting, in this process."""
    from fastvg.vision.encoders import load_encoder
    from fastvg.vision.preprocess import load_image

    enc = load_encoder("efficientnet-lite0", backend="onnx", spinning=spinning)
    paths = sorted(sota.glob("*/*.png"))[:32]
    frames = [load_image(p) for p in paths]
    feats = enc.encode(frames)
    rng = np.random.default_rng(0)
    protos = feats[rng.integers(0, len(feats), LABELS)] * rng.lognormal(0, 0.3, (LABELS, feats.shape[1]))
    protos = (protos / np.linalg.norm(protos, axis=1, keepdims=True)).astype(np.float32)
    single, match, both = [], [], []
    for i in range(REPEATS):
        t0 = time.perf_counter()
        q = enc.encode([frames[i % len(frames)]])
        t1 = time.perf_counter()
        q @ protos.T
        t2 = time.perf_counter()
        single.append(t1 - t0)
        match.append(t2 - t1)
        both.append(t2 - t0)
    batch = []
    for _ in range(max(3, REPEATS // 8)):
        t0 = time.perf_counter()
        enc.encode(frames)
        batch.append((time.perf_counter() - t0) / len(frames))
    ms = lambda v: float(np.median(v) * 1000)  # noqa: E731
    return {
        "encode_single_ms": ms(single),
        "encode_batch32_ms_per_image": ms(batch),
        "match_after_encode_ms": ms(match),
        "encode_then_match_ms": ms(both),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="fresh processes per setting, alternated (default 3)")
    ap.add_argument("--sota", default=None, help="SOTA folder (default: found as the commands find it)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    ap.add_argument("--child", choices=["on", "off"], help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.sota is None:
        from fastvg.data import find_dataset
        from fastvg.errors import FastvgError

        try:
            args.sota = str(find_dataset("sota"))
        except FastvgError as exc:
            print(exc, file=sys.stderr)
            return 2
    sota = Path(args.sota)
    if args.child:
        print(json.dumps(measure(args.child == "on", sota)))
        return 0
    if not sota.is_dir():
        print(f"No SOTA folder at {sota}; pass --sota DIR.", file=sys.stderr)
        return 2
    runs: dict[str, list[dict[str, float]]] = {"on": [], "off": []}
    for _ in range(args.rounds):
        for setting in ("on", "off"):
            out = subprocess.run(
                [sys.executable, __file__, "--child", setting, "--sota", str(sota)],
                capture_output=True,
                text=True,
                check=True,
            )
            runs[setting].append(json.loads(out.stdout.strip().splitlines()[-1]))
    result = {s: {k: float(np.median([r[k] for r in rs])) for k in rs[0]} for s, rs in runs.items()}
    result["rounds"] = args.rounds  # type: ignore[assignment]
    result["load_avg"] = os.getloadavg()[0]  # type: ignore[assignment]
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(
        f"ONNX Runtime thread spinning, EfficientNet-Lite0, {args.rounds} rounds, median ms "
        f"(load average {result['load_avg']:.1f})"
    )
    print(f"{'figure':32} {'spinning on':>12} {'off (default)':>14}")
    for key in result["on"]:  # type: ignore[union-attr]
        print(f"{key:32} {result['on'][key]:12.2f} {result['off'][key]:14.2f}")  # type: ignore[index]
    return 0


if __name__ == "__main__":
    sys.exit(main())
