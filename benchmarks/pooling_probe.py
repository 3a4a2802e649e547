"""Pooling and mid-level features of EfficientNet-Lite, measured from one forward pass (issue 17, round 2).

    python benchmarks/pooling_probe.py encode --encoder efficientnet-lite0 --size 224   # every set, orig + flip
    python benchmarks/pooling_probe.py evaluate --tag efficientnet-lite0@224 --recipes avg,gem3,avg+s5dw --flip

``encode`` exports (once, to ``--out``) an ONNX graph of the float network that
returns, per frame: the last feature map pooled by its average (``avg``, the
encoders' features), by the generalised mean of exponent 2, 3, 4, 6
(``gem2`` ...), as a 2 x 2 spatial pyramid (``pyr2``, 4 x 1280), and for the
last block of each of the last three stages its post-depthwise activation
(``s4_dw``, ``s5_dw``, ``s6_dw``: non-negative, 672 to 1920 channels) and its
output (``s4_avg`` ...: the linear bottleneck), each average-pooled. Features
of the sets of ``benchmarks/frontier.py`` (made the same way) go to ``--out``.
``evaluate`` L2-normalises each part of a recipe, concatenates them and runs
the thesis protocol (``frontier.evaluate_option``; ``--flip``: the mirror
average) for the three target cells. Float torch weights on ONNX Runtime, one
thread; SOTA: José Miguel Cano Santín (2019), CC BY 4.0.
"""

from __future__ import annotations

import argparse
import io
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import frontier as fr

KEYS = ["avg", "gem2", "gem3", "gem4", "gem6", "pyr2", "s4_dw", "s5_dw", "s6_dw", "s4_avg", "s5_avg", "s6_avg"]


def _stage_ends(model) -> list[int]:
    blocks = model._blocks
    out_ch = [b._project_conv.out_channels for b in blocks]
    return [i for i in range(len(blocks)) if i + 1 == len(blocks) or out_ch[i + 1] != out_ch[i]]


def _probe_module(model):
    import torch

    class Probe(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.m = model
            self.ends = _stage_ends(model)

        def forward(self, x):
            m, out = self.m, {}
            h = m._swish(m._bn0(m._conv_stem(x)))
            for i, b in enumerate(m._blocks):
                if i in self.ends[4:]:
                    s = self.ends.index(i)
                    y = b._swish(b._bn0(b._expand_conv(h))) if b._block_args.expand_ratio != 1 else h
                    out[f"s{s}_dw"] = b._swish(b._bn1(b._depthwise_conv(y))).mean(dim=(2, 3))
                h = b(h, drop_connect_rate=None)
                if i in self.ends[4:]:
                    out[f"s{self.ends.index(i)}_avg"] = h.mean(dim=(2, 3))
            f = m._swish(m._bn1(m._conv_head(h)))
            out["avg"] = f.mean(dim=(2, 3))
            for p in (2, 3, 4, 6):
                out[f"gem{p}"] = f.clamp(min=1e-6).pow(float(p)).mean(dim=(2, 3)).pow(1.0 / p)
            hh, ww = int(f.shape[2]), int(f.shape[3])
            a, c = (hh + 1) // 2, (ww + 1) // 2
            quads = [f[:, :, :a, :c], f[:, :, :a, ww - c :], f[:, :, hh - a :, :c], f[:, :, hh - a :, ww - c :]]
            out["pyr2"] = torch.cat([q.mean(dim=(2, 3)) for q in quads], 1)
            return tuple(out[k] for k in KEYS)

    return Probe().eval()


def _session(out: Path, encoder: str, size: int):
    import onnxruntime as ort
    import torch

    from fastvg.vision.efficientnet_lite import EFFICIENTNET_LITE, load_torch_model

    path = out / f"probe-{encoder}-{size}-{len(KEYS)}.onnx"
    if not path.exists():
        buf = io.BytesIO()
        with warnings.catch_warnings(), torch.inference_mode():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                _probe_module(load_torch_model(EFFICIENTNET_LITE[encoder])),
                (torch.zeros(2, 3, size, size),),
                buf,
                dynamo=False,
                opset_version=17,
                input_names=["images"],
                output_names=KEYS,
                dynamic_axes={"images": {0: "b"}, **{k: {0: "b"} for k in KEYS}},
            )
        path.write_bytes(buf.getvalue())
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def cmd_encode(args: argparse.Namespace) -> None:
    from fastvg.vision.efficientnet_lite import efficientnet_lite_input

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sess = None
    for s in args.sets.split(","):
        frames = labels = None
        for v in ("orig", "flip"):
            path = out / f"{s}__{args.encoder}@{args.size}__{v}.npz"
            if path.exists():
                continue
            if frames is None:
                frames, labels = fr.make_set(s)
            sess = sess or _session(out, args.encoder, args.size)
            t0 = time.perf_counter()
            imgs = [fr.view(f, v) for f in frames]
            parts: dict[str, list[np.ndarray]] = {}
            for i in range(0, len(imgs), 16):
                ys = sess.run(None, {"images": efficientnet_lite_input(imgs[i : i + 16], args.size)})
                for k, y in zip(KEYS, ys):
                    parts.setdefault(k, []).append(y)
            np.savez(path, labels=np.array(labels), **{k: np.concatenate(p) for k, p in parts.items()})
            print(f"{s} {args.encoder}@{args.size} {v}: {time.perf_counter() - t0:.0f} s", flush=True)


def _normalise(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


class _Features:
    """What frontier.evaluate_option reads: views[label] rows, and rows() with the mirror average."""

    def __init__(self, views: dict[str, dict[str, np.ndarray]]) -> None:
        self.views = views

    def rows(self, v, ids, beta, flipavg, logits=False):
        if flipavg:
            a, b = self.views["orig"], self.views["flip"]
            return np.stack([(_normalise(a[lbl][i : i + 1]) + _normalise(b[lbl][i : i + 1]))[0] / 2 for lbl, i in ids])
        return np.stack([self.views[v][lbl][i] for lbl, i in ids])


def recipe_parts(recipe: str) -> list[str]:
    """``avg+s5dw`` -> ["avg", "s5_dw"]: the keys whose normalised features are concatenated."""
    return [k if k in KEYS else f"{k[:2]}_{k[2:]}" for k in recipe.split("+")]


def cmd_evaluate(args: argparse.Namespace) -> None:
    out = Path(args.out)
    for s in args.sets.split(","):
        for recipe in args.recipes.split(","):
            views = {}
            for v in ("orig", "flip") if args.flip else ("orig",):
                with np.load(out / f"{s}__{args.tag}__{v}.npz") as d:
                    x = np.concatenate([_normalise(d[k].astype(np.float32)) for k in recipe_parts(recipe)], axis=1)
                    labels = d["labels"]
                views[v] = {str(lbl): x[labels == lbl] for lbl in sorted(set(labels.tolist()))}
            opt = {"query": "flipavg"} if args.flip else {}
            accs = [
                100 * fr.evaluate_option(_Features(views), opt, w, k, args.episodes)["accuracy"] for w, k in fr.CELLS
            ]
            cells = "  ".join(f"{a:5.1f}" for a in accs)
            flip = "flip" if args.flip else "    "
            print(f"{s:13s} {args.tag:24s} {recipe:16s} {flip} {cells}  mean {np.mean(accs):5.1f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="/tmp/fastvg-pooling")
    ap.add_argument("--sets", default=",".join(fr.SETS))
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("encode")
    p.add_argument("--encoder", default="efficientnet-lite0")
    p.add_argument("--size", type=int, default=224)
    p = sub.add_parser("evaluate")
    p.add_argument("--tag", default="efficientnet-lite0@224")
    p.add_argument("--recipes", default="avg,gem3,avg+pyr2,avg+s6dw,avg+s5dw,avg+s6dw+s5dw,avg+s6avg")
    p.add_argument("--flip", action="store_true")
    p.add_argument("--episodes", type=int, default=50)
    args = ap.parse_args()
    {"encode": cmd_encode, "evaluate": cmd_evaluate}[args.cmd](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
