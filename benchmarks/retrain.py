"""Retrain and update times of every few-shot head for a 20-way 10-shot support set, vs the thesis-style head.

    python benchmarks/retrain.py                 # table for docs/fewshot.md
    python benchmarks/retrain.py --repeats 9 --json

Support: SOTA images 0-9 of all 20 labels (EfficientNet-Lite0 features from
the feature cache; SOTA by José Miguel Cano Santín, CC BY 4.0). Measured in the
same run, interleaved, median of --repeats after one warm-up each:

- retrain: ``fit`` on the 200-image support set (what the agent does when a
  label is learned, SPEC 2.4);
- update: one more image of a known label, with ``partial_fit`` where the head
  has it, else a refit on the 201 images; and a new label of 5 images likewise.

The baseline is the thesis-style Matching Network: ``matching`` with
hidden=512, random init and 100 Adam epochs at lr 1e-3 (SPEC 2.3-2.4; the
thesis needed 26 s on its machine). Ratios are baseline / head.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("FASTVG_PROGRESS", "0")

from fastvg.experiments.datasets import load_imagefolder
from fastvg.fewshot import available_heads, create_head
from fastvg.fewshot.base import supports_partial_fit
from fastvg.measure import elapsed_ms

BASELINE = ("thesis-style matching", "matching", {"hidden": 512, "init": "random", "epochs": 100, "lr": 1e-3})


def measure(features: dict[str, np.ndarray], repeats: int) -> list[dict[str, object]]:
    """Median ms of retrain / update for each head and the baseline, measured interleaved."""
    labels = sorted(features)
    learned, new_label = labels[:-1], labels[-1]
    support = np.concatenate([features[k][:10] for k in labels])
    support_y = [k for k in labels for _ in range(10)]
    base_x = np.concatenate([features[k][:10] for k in learned])
    base_y = [k for k in learned for _ in range(10)]
    one_x, one_y = features[learned[0]][10:11], [learned[0]]
    new_x, new_y = features[new_label][10:15], [new_label] * 5
    contenders = [(name, name, {}) for name in available_heads()] + [BASELINE]
    times: dict[str, dict[str, list[float]]] = {
        c[0]: {"retrain": [], "add_example": [], "add_label": []} for c in contenders
    }
    kinds: dict[str, str] = {}
    for rep in range(repeats + 1):
        for title, name, params in contenders:

            def make(name: str = name, params: dict = params):
                return create_head(name, seed=0, **params)

            t_fit = elapsed_ms(make().fit, support, support_y)
            fitted = make().fit(base_x, base_y)
            if supports_partial_fit(fitted):
                kinds[title] = "partial_fit"
                t_one = elapsed_ms(fitted.partial_fit, one_x, one_y)
                t_new = elapsed_ms(make().fit(base_x, base_y).partial_fit, new_x, new_y)
            else:
                kinds[title] = "refit"
                t_one = elapsed_ms(make().fit, np.concatenate([base_x, one_x]), base_y + one_y)
                t_new = elapsed_ms(make().fit, np.concatenate([base_x, new_x]), base_y + new_y)
            if rep > 0:  # the first round warms every head up
                for key, value in (("retrain", t_fit), ("add_example", t_one), ("add_label", t_new)):
                    times[title][key].append(value)
    base = {k: statistics.median(v) for k, v in times[BASELINE[0]].items()}
    rows = []
    for title, name, params in contenders:
        med = {k: statistics.median(v) for k, v in times[title].items()}
        rows.append(
            {
                "head": title,
                "params": params,
                "update": kinds[title],
                **{f"{k}_ms": round(v, 2) for k, v in med.items()},
                **{f"{k}_speedup": round(base[k] / max(v, 1e-9), 1) for k, v in med.items()},
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    """Print the table (or JSON)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument(
        "--sota",
        default=None,
        help="SOTA ImageFolder tree (default: found as the commands find it; `fastvg data get sota`)",
    )
    p.add_argument("--encoder", default="efficientnet-lite0")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    from fastvg.data import find_dataset
    from fastvg.errors import FastvgError

    try:
        sota = Path(args.sota) if args.sota else find_dataset("sota")
    except FastvgError as exc:
        print(exc, file=sys.stderr)
        return 2
    data = load_imagefolder(sota, args.encoder)
    rows = measure(data.features, args.repeats)
    if args.json:
        print(json.dumps({"support": "20-way 10-shot", "encoder": data.encoder, "repeats": args.repeats, "rows": rows}))
        return 0
    print(
        f"20-way 10-shot support (200 {data.encoder} features), median of {args.repeats} runs, "
        f"ms (speed-up vs {BASELINE[0]})"
    )
    print(f"{'head':24s} {'retrain':>18s} {'+1 example':>18s} {'+1 label (5)':>18s}  update by")
    for r in rows:
        cells = [f"{r[k + '_ms']:9.1f} ({r[k + '_speedup']:6.1f}x)" for k in ("retrain", "add_example", "add_label")]
        print(f"{r['head']:24s} {cells[0]:>18s} {cells[1]:>18s} {cells[2]:>18s}  {r['update']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
