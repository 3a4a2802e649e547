"""The accuracy / speed frontier: every encoder and option, on SOTA and on sets made from the shared data.

    python benchmarks/frontier.py encode              # features of every set, encoder and view (cached)
    python benchmarks/frontier.py evaluate            # the grid of options, per set (JSON in the cache folder)
    python benchmarks/frontier.py speed               # ms per frame of every encoder (one run, same load)
    python benchmarks/frontier.py stream              # fusing the last frames of a stream (SOTA's frames in order)
    python benchmarks/frontier.py report --plot docs/img/accuracy-frontier.png   # tables + plot from the JSON

Data sets (made at run time from ../shared/datasets, nothing is copied into
the repository):

- ``sota``: SOTA as it is (José Miguel Cano Santín, 2019, CC BY 4.0);
- ``sota-reframe``: every SOTA image cropped to a 70% window at a seeded random
  offset and resized back: another camera's framing and zoom;
- ``sota-cast``: a warm colour cast, gamma 1.4 and 25% less contrast: another
  sensor and white balance;
- ``sota-lowres``: down to 80 px and back with sensor noise (sigma 6): a
  cheap webcam far away;
- ``omniglot``: 60 evaluation characters of Omniglot (every 11th), 20 drawers
  each, through the same ImageNet encoders (far from their training data).

Views (teach-time support and test-time augmentation): ``orig``, ``flip`` (the
mirror), ``c80`` (centre 80% crop, resized back), ``fc80`` (its mirror), and
for lite0 the four 80% corner crops ``tl``, ``tr``, ``bl``, ``br``.

Features are kept in ``--cache`` (default /tmp/fastvg-frontier) as one .npz per
(set, encoder, view). Options are never chosen on SOTA alone: the evaluation
prints every set, and the choice is the option that wins across the made sets.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parents[1]


def _shared() -> Path:
    """../shared/datasets of the checkout (or of the folder above a worktree), or $FASTVG_SHARED/datasets."""
    if "FASTVG_SHARED" in os.environ:
        return Path(os.environ["FASTVG_SHARED"]) / "datasets"
    for up in REPO.parents:
        if (up / "shared" / "datasets").is_dir():
            return up / "shared" / "datasets"
    return REPO.parent / "shared" / "datasets"


SHARED = _shared()
DEFAULT_CACHE = Path(os.environ.get("FRONTIER_CACHE", "/tmp/fastvg-frontier"))

SETS = ("sota", "sota-reframe", "sota-cast", "sota-lowres", "omniglot")
BASE_VIEWS = ("orig", "flip", "c80", "fc80")
CORNER_VIEWS = ("tl", "tr", "bl", "br")


# ------------------------------------------------------------------ data sets


def _resize(img: np.ndarray, w: int, h: int) -> np.ndarray:
    return np.asarray(Image.fromarray(img).resize((w, h), Image.Resampling.BILINEAR), dtype=np.uint8)


def _sota_frames() -> tuple[list[np.ndarray], list[str]]:
    from fastvg.experiments.datasets import imagefolder_paths
    from fastvg.vision.preprocess import load_image

    frames, labels = [], []
    for lbl, paths in sorted(imagefolder_paths(SHARED / "sota").items()):
        seen = set()
        for p in paths:
            img = load_image(p)
            key = img.tobytes()
            if key in seen:  # cup14 == cup18: kept once, as load_imagefolder does
                continue
            seen.add(key)
            frames.append(img)
            labels.append(lbl)
    return frames, labels


def _reframe(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    h, w = img.shape[:2]
    ch, cw = int(0.7 * h), int(0.7 * w)
    y, x = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    return _resize(np.ascontiguousarray(img[y : y + ch, x : x + cw]), w, h)


def _cast(img: np.ndarray) -> np.ndarray:
    x = img.astype(np.float32) / 255.0
    x = x**1.4
    x = 0.5 + 0.75 * (x - 0.5)
    x *= np.array([1.12, 1.0, 0.78], dtype=np.float32)
    return np.clip(255.0 * x, 0, 255).astype(np.uint8)


def _lowres(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    h, w = img.shape[:2]
    small = _resize(img, 80, 80)
    up = _resize(small, w, h).astype(np.float32) + rng.normal(0, 6.0, img.shape)
    return np.clip(up, 0, 255).astype(np.uint8)


def _omniglot_frames() -> tuple[list[np.ndarray], list[str]]:
    with np.load(SHARED / "omniglot" / "images_evaluation.npz") as d:
        images = d["images"]
    frames, labels = [], []
    for c in range(0, images.shape[0], 11)[:60]:
        for j in range(images.shape[1]):
            g = images[c, j].astype(np.uint8) * 255
            frames.append(np.repeat(g[:, :, None], 3, axis=2))
            labels.append(f"char{c:03d}")
    return frames, labels


def make_set(name: str) -> tuple[list[np.ndarray], list[str]]:
    """Frames and labels of one of SETS, made deterministically."""
    if name == "omniglot":
        return _omniglot_frames()
    frames, labels = _sota_frames()
    rng = np.random.default_rng(17)
    if name == "sota-reframe":
        frames = [_reframe(f, rng) for f in frames]
    elif name == "sota-cast":
        frames = [_cast(f) for f in frames]
    elif name == "sota-lowres":
        frames = [_lowres(f, rng) for f in frames]
    elif name != "sota":
        raise SystemExit(f"unknown set {name}; choose from {', '.join(SETS)}")
    return frames, labels


# ------------------------------------------------------------------ views


def view(frame: np.ndarray, name: str) -> np.ndarray:
    """One named view of a frame, same size as the frame."""
    from fastvg.vision.views import make_view

    return make_view(frame, name)


# ------------------------------------------------------------------ encoding


def feature_path(cache: Path, set_name: str, encoder: str, view_name: str) -> Path:
    return cache / f"{set_name}__{encoder}__{view_name}.npz"


def encoder_views(encoder: str) -> tuple[str, ...]:
    """The views encoded for an encoder: the corner crops for the float lite0 only (they did not pay)."""
    if encoder == "efficientnet-lite0":
        return BASE_VIEWS + CORNER_VIEWS
    return BASE_VIEWS


def load_frontier_encoder(name: str):
    """An encoder by registry name (``efficientnet-lite2-gem-int8``: the int8 model of the GeM-pooled graph)."""
    from fastvg.vision.encoders import load_encoder

    return load_encoder(name)


def cmd_encode(args: argparse.Namespace) -> None:
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    for enc_name in args.encoders.split(","):
        enc = None
        for set_name in args.sets.split(","):
            views = (
                [v for v in encoder_views(enc_name) if v in args.views.split(",")]
                if args.views
                else encoder_views(enc_name)
            )
            todo = [v for v in views if not feature_path(cache, set_name, enc_name, v).exists()]
            if not todo:
                continue
            frames, labels = make_set(set_name)
            enc = enc or load_frontier_encoder(enc_name)
            for v in todo:
                t0 = time.perf_counter()
                imgs = [view(f, v) for f in frames]
                feats = enc.encode(imgs)
                np.savez(feature_path(cache, set_name, enc_name, v), features=feats, labels=np.array(labels))
                print(f"{set_name} {enc_name} {v}: {len(imgs)} images in {time.perf_counter() - t0:.1f} s", flush=True)


def load_features(cache: Path, set_name: str, encoder: str, view_name: str) -> tuple[np.ndarray, np.ndarray]:
    with np.load(feature_path(cache, set_name, encoder, view_name)) as d:
        return d["features"].astype(np.float32), d["labels"]


# ------------------------------------------------------------------ evaluation

#: The three target cells (SOTA thesis protocol): (ways, shots).
CELLS = ((5, 1), (20, 1), (20, 5))


def option_name(opt: dict) -> str:
    parts = [
        opt.get("query", "orig") if opt.get("query", "orig") != "orig" else "",
        "views=" + "+".join(opt["views"]) if tuple(opt.get("views", ("orig",))) != ("orig",) else "",
        opt.get("transform", "identity") + (f"{opt['beta']}" if opt.get("transform") == "power" else "")
        if opt.get("transform", "identity") != "identity"
        else "",
        opt.get("head", "prototype") + (f"(s={opt['shrinkage']})" if "shrinkage" in opt else "")
        if opt.get("head", "prototype") != "prototype"
        else "",
        "transductive" if opt.get("transductive") else "",
        "+logits" if opt.get("logits") else "",
    ]
    return ", ".join(p for p in parts if p) or "plain SimpleShot"


def _normalise(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)


def classifier_layer(encoder: str) -> tuple[np.ndarray, np.ndarray]:
    """The ImageNet classifier (1000 x 1280 weights, bias) of an EfficientNet-Lite encoder (int8 or float)."""
    from fastvg.vision.efficientnet_lite import EFFICIENTNET_LITE, load_torch_model

    base = encoder.replace("-int8", "").replace("-flip", "")
    path = DEFAULT_CACHE / f"fc_{base}.npz"
    if not path.exists():
        fc = load_torch_model(EFFICIENTNET_LITE[base])._fc
        np.savez(path, W=fc.weight.detach().numpy(), b=fc.bias.detach().numpy())
    with np.load(path) as d:
        return d["W"].astype(np.float32), d["b"].astype(np.float32)


class SetFeatures:
    """Every view's features of one (set, encoder), rows grouped by label (in file order)."""

    def __init__(self, cache: Path, set_name: str, encoder: str) -> None:
        self.views: dict[str, dict[str, np.ndarray]] = {}
        for v in encoder_views(encoder):
            path = feature_path(cache, set_name, encoder, v)
            if not path.exists():
                continue
            x, labels = load_features(cache, set_name, encoder, v)
            self.views[v] = {str(lbl): x[labels == lbl] for lbl in sorted(set(labels.tolist()))}
        self.fc_w, self.fc_b = classifier_layer(encoder)
        self._memo: dict[tuple, dict[str, np.ndarray]] = {}
        if "orig" not in self.views:
            raise SystemExit(f"no features of {set_name} / {encoder} in {cache}: run `encode` first")

    def matrix(self, view_name: str, beta: float | None, flipavg: bool, logits: bool) -> dict[str, np.ndarray]:
        """label -> rows of one view under the options, computed once per set and options."""
        key = (view_name, beta, flipavg, logits)
        if key in self._memo:
            return self._memo[key]

        def get(v: str) -> dict[str, np.ndarray]:
            out = {}
            for lbl, raw in self.views[v].items():
                x = np.sqrt(raw) if beta == 0.5 else (raw**beta if beta is not None else raw)
                if logits:  # the ImageNet classifier's logits of the same features, beside them (equal weight)
                    x = np.concatenate([_normalise(x), _normalise(raw @ self.fc_w.T + self.fc_b)], axis=1)
                out[lbl] = x
            return out

        if flipavg:
            partner = {"orig": "flip", "flip": "orig", "c80": "fc80", "fc80": "c80"}[view_name]
            a, b = get(view_name), get(partner)
            result = {lbl: (_normalise(a[lbl]) + _normalise(b[lbl])) / 2 for lbl in a}
        else:
            result = get(view_name)
        self._memo[key] = result
        return result

    def rows(
        self, view_name: str, ids: Sequence[tuple[str, int]], beta: float | None, flipavg: bool, logits: bool = False
    ) -> np.ndarray:
        m = self.matrix(view_name, beta, flipavg, logits)
        return np.stack([m[lbl][i] for lbl, i in ids])


def _transductive(
    head, support: np.ndarray, support_labels: list[str], query: np.ndarray, steps: int = 10, scale: float = 10.0
) -> np.ndarray:
    """Soft k-means refinement of centred prototypes with the unlabelled queries (Ren et al. 2018); scores."""
    from fastvg.fewshot.prototypes import l2_normalise

    classes = list(head.classes_)
    idx = np.array([classes.index(s) for s in support_labels])
    mean = np.concatenate([support, query]).mean(axis=0)
    s = l2_normalise(support - mean)
    q = l2_normalise(query - mean)
    sums = np.zeros((len(classes), s.shape[1]), dtype=np.float32)
    np.add.at(sums, idx, s)
    counts = np.bincount(idx, minlength=len(classes)).astype(np.float32)
    protos = l2_normalise(sums)
    for _ in range(steps):
        logits = scale * q @ protos.T
        w = np.exp(logits - logits.max(axis=1, keepdims=True))
        w /= w.sum(axis=1, keepdims=True)
        protos = l2_normalise(sums + w.T @ q)
    del counts
    return q @ protos.T


def evaluate_option(data: SetFeatures, opt: dict, ways: int, shots: int, episodes: int, seed: int = 0) -> dict:
    """Mean accuracy and 95% CI of one option on thesis-protocol episodes (queries one by one)."""
    from fastvg.fewshot.base import create_head
    from fastvg.fewshot.episodes import EpisodeSampler
    from fastvg.fewshot.evaluation import mean_ci95
    from fastvg.fewshot.transforms import create_transform

    views = tuple(opt.get("views", ("orig",)))
    if any(v not in data.views for v in views):
        return {}
    beta = opt.get("beta") if opt.get("transform") == "power" else None
    flipavg = opt.get("query") == "flipavg"
    if flipavg and "flip" not in data.views:
        return {}
    sampler = EpisodeSampler(data.views["orig"], ways, shots, 10, seed=seed, protocol="thesis")
    accs = np.empty(episodes)
    fit_s = 0.0
    for e in range(episodes):
        ep = sampler.sample()
        lg = bool(opt.get("logits"))
        support = np.concatenate([data.rows(v, ep.support_ids, beta, flipavg, lg) for v in views])
        labels = [lbl for _ in views for lbl in ep.support_labels]
        query = data.rows("orig", ep.query_ids, beta, flipavg, lg)
        t0 = time.perf_counter()
        if opt.get("transform") == "whiten":
            tr = create_transform("whiten", shrinkage=opt.get("wshrink", 0.5)).fit(support)
            support, query = tr.transform(support), tr.transform(query)
        params = {"shrinkage": opt["shrinkage"]} if "shrinkage" in opt else {}
        head = create_head(opt.get("head", "prototype"), **params).fit(support, labels)
        fit_s += time.perf_counter() - t0
        if opt.get("transductive"):
            scores = _transductive(head, support, labels, query)
        else:
            scores = (
                np.concatenate([head.predict_proba(query[i : i + 1]) for i in range(0, len(query), 1)])
                if opt.get("one_by_one")
                else head.predict_proba(query)
            )
        pred = np.asarray(head.classes_)[np.argmax(scores, axis=1)]
        accs[e] = float(np.mean(pred == np.asarray(ep.query_labels)))
    acc, ci = mean_ci95(accs)
    return {"accuracy": acc, "ci95": ci, "fit_ms": 1000 * fit_s / episodes}


def default_grid(encoder: str) -> list[dict]:
    """Every option measured for one encoder (the first is the plain SimpleShot baseline)."""
    flip = ("orig", "flip")
    views4 = ("orig", "flip", "c80", "fc80")
    return [
        {},
        {"transform": "power", "beta": 0.5},
        {"views": flip},
        {"views": views4},
        {"query": "flipavg"},
        {"logits": True},
        {"logits": True, "views": flip},
        {"logits": True, "views": views4},
        {"logits": True, "query": "flipavg"},
        {"head": "lda", "shrinkage": 0.5},
        {"transform": "whiten", "wshrink": 0.5},
        {"logits": True, "views": flip, "transductive": True},
        *extra_grid(),
    ]


def frontier_grid() -> list[dict]:
    """The options of the frontier plot for every encoder (int8 ones included)."""
    lda = {"head": "lda", "shrinkage": 0.5}
    return [
        {},
        {"query": "flipavg"},
        lda,
        {"logits": True},
        {"logits": True, **lda},
        {"query": "flipavg", **lda},
        {"query": "flipavg", "logits": True, **lda},
    ]


def gem_grid() -> list[dict]:
    """The options measured with the -gem encoders: alone, with the mirror average, with LDA at five shots."""
    lda = {"head": "lda", "shrinkage": 0.5}
    return [{}, {"query": "flipavg"}, lda, {"query": "flipavg", **lda}]


def extra_grid() -> list[dict]:
    """The combinations of the options that paid alone: LDA (5-shot), logits (1-shot), flip (both)."""
    return [
        {"logits": True, "head": "lda", "shrinkage": 0.5},
        {"logits": True, "query": "flipavg", "head": "lda", "shrinkage": 0.5},
        {"query": "flipavg", "head": "lda", "shrinkage": 0.5},
        {"transform": "power", "beta": 0.5, "logits": True, "head": "lda", "shrinkage": 0.5},
        {"query": "flipavg", "transform": "power", "beta": 0.5},
        {"query": "flipavg", "transform": "power", "beta": 0.5, "head": "lda", "shrinkage": 0.5},
    ]


def cmd_evaluate(args: argparse.Namespace) -> None:
    cache = Path(args.cache)
    out_path = Path(args.out)
    results = json.loads(out_path.read_text()) if out_path.exists() else {}
    for set_name in args.sets.split(","):
        for enc in args.encoders.split(","):
            try:
                data = SetFeatures(cache, set_name, enc)
            except SystemExit as exc:
                print(exc, file=sys.stderr)
                continue
            grid = {
                "all": default_grid(enc),
                "extra": extra_grid(),
                "frontier": frontier_grid(),
                "gem": gem_grid(),
            }[args.grid]
            for opt in grid:
                name = option_name(opt)
                key = f"{set_name} | {enc} | {name}"
                if key in results and not args.force:
                    continue
                row = {"set": set_name, "encoder": enc, "option": name, "spec": opt}
                for ways, shots in CELLS:
                    row[f"{ways}w{shots}s"] = evaluate_option(data, opt, ways, shots, args.episodes)
                if not any(row[f"{w}w{k}s"] for w, k in CELLS):
                    continue  # a view the option needs was not encoded
                results[key] = row
                cells = "  ".join(f"{100 * row[f'{w}w{s}s'].get('accuracy', float('nan')):5.1f}" for w, s in CELLS)
                print(f"{set_name:13s} {enc:24s} {cells}  {name}", flush=True)
                out_path.write_text(json.dumps(results, indent=1))


# ------------------------------------------------------------------ evidence from the stream


def thumbnails(set_name: str) -> dict[str, list[np.ndarray]]:
    """label -> 32 x 32 grey thumbnails in [0, 1] of its frames, in file order (the steadiness test's input)."""
    from fastvg.vision.stream import thumbnail

    frames, labels = make_set(set_name)
    out: dict[str, list[np.ndarray]] = {}
    for f, lbl in zip(frames, labels):
        out.setdefault(lbl, []).append(thumbnail(f))
    return out


def cmd_stream(args: argparse.Namespace) -> None:
    """Fusing the last frames of a stream: a query is averaged with up to m frames before it (file order).

    SOTA's frames of an object were taken one after the other (a turn of the
    object, then other places), so "the frames before" are what a camera saw
    before. A frame in the episode's support is never fused. With the
    steadiness test, only earlier frames whose thumbnail differs from the
    query's by less than ``--steady`` (mean absolute difference, 0..1) count.
    """
    from fastvg.fewshot.base import create_head
    from fastvg.fewshot.episodes import EpisodeSampler
    from fastvg.fewshot.evaluation import mean_ci95
    from fastvg.vision.stream import frame_difference

    cache = Path(args.cache)
    results = {}
    for set_name in args.sets.split(","):
        thumbs = thumbnails(set_name)
        for enc in args.encoders.split(","):
            data = SetFeatures(cache, set_name, enc)
            m_orig = data.matrix("orig", None, False, bool(args.logits))
            for fuse, steady in ((1, None), (2, None), (3, None), (3, args.steady)):
                row = {}
                for ways, shots in CELLS:
                    sampler = EpisodeSampler(data.views["orig"], ways, shots, 10, seed=0, protocol="thesis")
                    accs, fused_share = [], []
                    for _ in range(args.episodes):
                        ep = sampler.sample()
                        support_set = set(ep.support_ids)
                        support = np.stack([m_orig[lbl][i] for lbl, i in ep.support_ids])
                        head = create_head("prototype").fit(support, ep.support_labels)
                        qs = []
                        for lbl, i in ep.query_ids:
                            rows = [m_orig[lbl][i]]
                            for j in range(i - 1, max(-1, i - fuse), -1):
                                if (lbl, j) in support_set:
                                    continue
                                if steady is not None and frame_difference(thumbs[lbl][i], thumbs[lbl][j]) >= steady:
                                    break  # the view changed: older frames show something else
                                rows.append(m_orig[lbl][j])
                            fused_share.append(len(rows) > 1)
                            qs.append(np.mean(rows, axis=0))  # raw scale, as the support (the head centres first)
                        pred = np.asarray(head.classes_)[np.argmax(head.predict_proba(np.stack(qs)), axis=1)]
                        accs.append(float(np.mean(pred == np.asarray(ep.query_labels))))
                    acc, ci = mean_ci95(np.array(accs))
                    row[f"{ways}w{shots}s"] = {"accuracy": acc, "ci95": ci, "fused": float(np.mean(fused_share))}
                name = f"{set_name} | {enc} | fuse {fuse}" + (f", steady < {steady}" if steady is not None else "")
                results[name] = row
                cells = "  ".join(
                    f"{100 * row[f'{w}w{s}s']['accuracy']:5.1f} ({100 * row[f'{w}w{s}s']['fused']:3.0f}%)"
                    for w, s in CELLS
                )
                print(f"{name:60s} {cells}", flush=True)
    Path(args.out).write_text(json.dumps(results, indent=1))


# ------------------------------------------------------------------ speed


def _speed_encoder(name: str, threads: int):
    """A fresh encoder with this many ONNX Runtime threads (``-flip``: the mirror average of one)."""
    from fastvg.vision.encoders import FlipAveraged, load_encoder

    if name.endswith("-flip"):
        return FlipAveraged(load_encoder(name[: -len("-flip")], threads=threads))
    return load_encoder(name, threads=threads)


def cmd_speed(args: argparse.Namespace) -> None:
    """ms per new frame: encode + match against 1,000 labels x 5, wall clock and CPU time of this process.

    Every encoder is timed in the same rounds, interleaved, so they share the
    machine's load; the figures are medians over the rounds. On a machine
    shared with other jobs the CPU time (one ONNX Runtime thread:
    ``--threads 1``) is the stable figure; wall-clock milliseconds on the idle
    2-core machine are what ``fastvg bench --encoder E`` reports.
    """
    from fastvg.fewshot.base import create_head

    frames, _ = make_set("sota")
    names = args.encoders.split(",")
    encoders = {n: _speed_encoder(n, args.threads) for n in names}
    rng = np.random.default_rng(0)
    heads = {}
    for n, enc in encoders.items():
        base = enc.encode(frames[:20])
        x = np.repeat(base, 250, axis=0) * rng.lognormal(0, 0.3, (5000, base.shape[1])).astype(np.float32)
        heads[n] = create_head("prototype").fit(x, [f"l{i // 5}" for i in range(5000)])
    frame_ms: dict[str, list[float]] = {n: [] for n in names}
    cpu_ms: dict[str, list[float]] = {n: [] for n in names}
    for r in range(args.rounds):
        for n, enc in encoders.items():
            f = frames[(r * 7) % len(frames)].copy()
            f[0, 0, 0] ^= 1 + r % 200  # a frame never seen before
            t0, c0 = time.perf_counter(), time.process_time()
            q = enc.encode([f])
            heads[n].predict_proba(q)
            frame_ms[n].append(1000 * (time.perf_counter() - t0))
            cpu_ms[n].append(1000 * (time.process_time() - c0))
    out = {
        n: {"frame_ms": float(np.median(frame_ms[n])), "cpu_ms": float(np.median(cpu_ms[n])), "threads": args.threads}
        for n in names
    }
    out["_load"] = os.getloadavg()
    print(json.dumps(out, indent=1))
    Path(args.out).write_text(json.dumps(out, indent=1))


# ------------------------------------------------------------------ report


def plain_of(encoder: str) -> str:
    """The encoder whose plain SimpleShot is the baseline of ``encoder``: the same network and quantisation with
    the average-pooled features (``efficientnet-lite2-gem-int8`` -> ``efficientnet-lite2-int8``)."""
    return encoder.replace("-gem", "")


def _shown_option(encoder: str, option: str) -> str:
    """An option's name in the tables: "plain SimpleShot" only where the features are the plain ones."""
    return "prototype head" if option == "plain SimpleShot" and plain_of(encoder) != encoder else option


def _query_encoder(encoder: str, spec: dict) -> str:
    """The encoder a camera frame goes through under an option (flipavg doubles the forward passes)."""
    return encoder + ("-flip" if spec.get("query") == "flipavg" else "")


def cmd_report(args: argparse.Namespace) -> None:
    """Markdown tables (per set and the frontier) and the frontier plot, from the saved JSON."""
    results = {}
    for path in args.results.split(","):
        if Path(path).exists():
            results.update(json.loads(Path(path).read_text()))
    speed = json.loads(Path(args.speed).read_text()) if Path(args.speed).exists() else {}
    cells = [f"{w}w{s}s" for w, s in CELLS]
    sets = [s for s in SETS if any(r["set"] == s for r in results.values())]
    encoders = list(dict.fromkeys(r["encoder"] for r in results.values()))

    def acc(r: dict, c: str) -> float:
        return 100 * r[c].get("accuracy", float("nan"))

    # per set: each option's three cells and its gain over plain SimpleShot on the same encoder
    for set_name in sets:
        print(f"\n#### {set_name}\n")
        print("| encoder | option | CPU ms / frame | 5-way 1-shot | 20-way 1-shot | 20-way 5-shot | mean gain |")
        print("|---|---|---|---|---|---|---|")
        for enc in encoders:
            rows = [r for r in results.values() if r["set"] == set_name and r["encoder"] == enc]
            base = results.get(f"{set_name} | {plain_of(enc)} | plain SimpleShot")
            for r in rows:
                ms = speed.get(_query_encoder(enc, r["spec"]), {}).get("cpu_ms")
                gain = np.mean([acc(r, c) - acc(base, c) for c in cells]) if base else float("nan")
                ci = r[cells[0]].get("ci95", 0) * 100
                print(
                    f"| {enc} | {_shown_option(enc, r['option'])} | {'' if ms is None else f'{ms:.1f}'} | "
                    + " | ".join(
                        f"{acc(r, c):.1f}" + (f" ± {100 * r[c]['ci95']:.1f}" if c == cells[0] else "") for c in cells
                    )
                    + f" | {gain:+.1f} |"
                )
        del ci
    # across the made sets (not SOTA): mean gain over plain SimpleShot, per encoder and option
    made = [s for s in sets if s != "sota"]
    if not made:
        return
    print("\n#### Mean gain over plain SimpleShot on the made sets (" + ", ".join(made) + ")\n")
    print("| encoder | option | " + " | ".join(made) + " | mean | worst |")
    print("|---|---|" + "---|" * (len(made) + 2))
    for enc in encoders:
        options = list(dict.fromkeys(r["option"] for r in results.values() if r["encoder"] == enc))
        for opt in options:
            gains = []
            for set_name in made:
                r = results.get(f"{set_name} | {enc} | {opt}")
                b = results.get(f"{set_name} | {plain_of(enc)} | plain SimpleShot")
                gains.append(np.mean([acc(r, c) - acc(b, c) for c in cells]) if r and b else float("nan"))
            g = np.array(gains)
            print(
                f"| {enc} | {_shown_option(enc, opt)} | "
                + " | ".join(f"{x:+.1f}" for x in g)
                + f" | {np.nanmean(g):+.1f} | {np.nanmin(g):+.1f} |"
            )
    if args.plot:
        _plot(results, speed, Path(args.plot))


def _plot(results: dict, speed: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = [f"{w}w{s}s" for w, s in CELLS]
    titles = ["5-way 1-shot", "20-way 1-shot", "20-way 5-shot"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    colours = {}
    for r in results.values():
        if r["set"] != "sota" or r["spec"].get("transductive"):
            continue
        qe = _query_encoder(r["encoder"], r["spec"])
        ms = speed.get(qe, {}).get("cpu_ms")
        if ms is None:
            continue
        c = colours.setdefault(r["encoder"], f"C{len(colours)}")
        for ax, cell in zip(axes, cells):
            ax.scatter(
                ms,
                100 * r[cell]["accuracy"],
                color=c,
                s=18,
                marker="*" if _shown_option(r["encoder"], r["option"]) == "plain SimpleShot" else "o",
            )
    for ax, title, target in zip(axes, titles, (88, 75, 92)):
        ax.axhline(target, color="grey", ls="--", lw=0.8)
        ax.set_title(f"SOTA, {title} (target {target}%)")
        ax.set_xlabel("CPU ms per new frame (encode + match, 1,000 labels; 1 thread)")
        ax.set_ylabel("accuracy (%)")
        ax.grid(alpha=0.3)
    handles = [plt.Line2D([], [], color=c, marker="o", ls="", label=e) for e, c in colours.items()]
    handles.append(plt.Line2D([], [], color="k", marker="*", ls="", label="plain SimpleShot"))
    axes[0].legend(handles=handles, fontsize=7, loc="lower right")
    fig.suptitle(
        "fastvg accuracy / speed frontier (SOTA: José Miguel Cano Santín, 2019, CC BY 4.0; benchmarks/frontier.py)",
        fontsize=9,
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"\nwrote {out}")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cache", default=str(DEFAULT_CACHE))
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("encode")
    p.add_argument("--sets", default=",".join(SETS))
    p.add_argument("--encoders", default="efficientnet-lite0,efficientnet-lite1,efficientnet-lite2")
    p.add_argument("--views", default="", help="comma-separated views (default: every view of the encoder)")
    p = sub.add_parser("evaluate")
    p.add_argument("--sets", default=",".join(SETS))
    p.add_argument("--encoders", default="efficientnet-lite0,efficientnet-lite1,efficientnet-lite2")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--out", default=str(DEFAULT_CACHE / "grid.json"))
    p.add_argument("--force", action="store_true")
    p.add_argument(
        "--grid",
        choices=("all", "extra", "frontier", "gem"),
        default="all",
        help="all options, only the combinations, the frontier's (for int8 encoders), or the -gem encoders'",
    )
    p = sub.add_parser("stream")
    p.add_argument("--sets", default="sota,sota-reframe,sota-cast,sota-lowres")
    p.add_argument("--encoders", default="efficientnet-lite0")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--steady", type=float, default=0.05)
    p.add_argument("--logits", action="store_true")
    p.add_argument("--out", default=str(DEFAULT_CACHE / "stream.json"))
    p = sub.add_parser("report")
    p.add_argument(
        "--results",
        default=",".join(
            str(DEFAULT_CACHE / f)
            for f in (
                "grid.json",
                "grid2.json",
                "grid-int8.json",
                "grid-int8b.json",
                "grid-extra.json",
                "grid-extra2.json",
                "grid-gem.json",
            )
        ),
        help="comma-separated JSON files",
    )
    p.add_argument("--speed", default=str(DEFAULT_CACHE / "speed.json"))
    p.add_argument("--plot", default="")
    p = sub.add_parser("speed")
    p.add_argument(
        "--encoders",
        default=",".join(
            f"efficientnet-lite{i}{g}{q}{f}"
            for i in (0, 1, 2)
            for g in ("", "-gem")
            for q in ("", "-int8")
            for f in ("", "-flip")
        ),
    )
    p.add_argument("--rounds", type=int, default=30)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=str(DEFAULT_CACHE / "speed.json"))
    args = ap.parse_args(argv)
    commands = {
        "encode": cmd_encode,
        "evaluate": cmd_evaluate,
        "speed": cmd_speed,
        "stream": cmd_stream,
        "report": cmd_report,
    }
    commands[args.cmd](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
