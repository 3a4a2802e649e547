"""Foreground-weighted pooling and local-descriptor re-ranking from the last feature map (issue 17, round 3).

    python benchmarks/dense_probe.py encode --encoder efficientnet-lite0            # the 7 x 7 maps, every set
    python benchmarks/dense_probe.py pool --recipes avg,gem3,crow,border,centre     # pooled recipes vs plain SimpleShot
    python benchmarks/dense_probe.py dn4 --topk 5                                   # DN4 re-ranking of the top-k labels

``encode`` runs the float network once per frame (ONNX Runtime) and keeps its
last feature map (1280 x 7 x 7 for lite0 at 224 px, float16) per set in
``--out``. Sets: ``sota`` (SOTA as it is, ``benchmarks/frontier.py``'s) and the
ImageFolder sets of ``python benchmarks/photo_sets.py /tmp/sets``
(``sota-cast``, ``table``, ``shelf``, ``omniglot-eval``).

``pool`` turns each map into one vector by a recipe (:data:`RECIPES`), then runs
the thesis protocol of ``fastvg evaluate`` (the same episodes for every recipe:
the sampler's draws depend only on the seed and the set's sizes) with the
SimpleShot head of the product (support-mean centring, L2 normalisation,
nearest class mean), each query on its own. ``avg`` is the encoders' features,
so its row is plain SimpleShot.

``dn4`` scores a query against a label by DN4's image-to-class measure (Li et
al. 2019): for each of the query's cells the cosine of its nearest cell among
all the label's support cells, summed over the query's cells. Only the top-k
labels of the global (``avg``) match are re-scored, so matching stays cheap
with many labels. Per (query frame, support frame, query cell) the best cell
cosine is computed once per set, which makes every episode's image-to-class
score a max over the label's support frames.

Nothing here is fitted on SOTA: every weight is a fixed rule of the frame's own
map (or the literature's constant, named where it is used).
SOTA: José Miguel Cano Santín (2019), CC BY 4.0. Omniglot: Lake et al., MIT.
"""

from __future__ import annotations

import argparse
import io
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import frontier as fr

SETS = ("sota", "sota-cast", "table", "shelf", "omniglot-eval")
CELLS = fr.CELLS


# ------------------------------------------------------------------ data and encoding


def load_set(name: str, root: Path) -> tuple[list[np.ndarray], list[str]]:
    """Frames and labels: SOTA from the shared data, any other name from the ImageFolder root/name."""
    if name == "sota":
        return fr.make_set("sota")
    from fastvg.experiments.datasets import imagefolder_paths
    from fastvg.vision.preprocess import load_image

    frames, labels = [], []
    for lbl, paths in sorted(imagefolder_paths(root / name).items()):
        for p in paths:
            frames.append(load_image(p))
            labels.append(lbl)
    return frames, labels


def _session(out: Path, encoder: str):
    import onnxruntime as ort
    import torch

    from fastvg.vision.efficientnet_lite import EFFICIENTNET_LITE, load_torch_model

    spec = EFFICIENTNET_LITE[encoder]
    path = out / f"map-{encoder}.onnx"
    if not path.exists():

        class Map(torch.nn.Module):
            def __init__(self, model) -> None:
                super().__init__()
                self.model = model

            def forward(self, x):
                return self.model.extract_features(x)

        buf = io.BytesIO()
        with warnings.catch_warnings(), torch.inference_mode():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                Map(load_torch_model(spec)).eval(),
                (torch.zeros(2, 3, spec.input_size, spec.input_size),),
                buf,
                dynamo=False,
                opset_version=17,
                input_names=["images"],
                output_names=["map"],
                dynamic_axes={"images": {0: "b"}, "map": {0: "b"}},
            )
        path.write_bytes(buf.getvalue())
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 2
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"]), spec.input_size


def map_path(out: Path, set_name: str, encoder: str, view: str) -> Path:
    return out / f"{set_name}__{encoder}__{view}.npz"


def cmd_encode(args: argparse.Namespace) -> None:
    from fastvg.vision.efficientnet_lite import efficientnet_lite_input

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sess = size = None
    for s in args.sets.split(","):
        for v in args.views.split(","):
            path = map_path(out, s, args.encoder, v)
            if path.exists():
                continue
            frames, labels = load_set(s, Path(args.root))
            if sess is None:
                sess, size = _session(out, args.encoder)
            t0 = time.perf_counter()
            imgs = [fr.view(f, v) for f in frames]
            maps = [
                sess.run(None, {"images": efficientnet_lite_input(imgs[i : i + 16], size)})[0].astype(np.float16)
                for i in range(0, len(imgs), 16)
            ]
            np.savez(path, labels=np.array(labels), maps=np.concatenate(maps))
            print(f"{s} {args.encoder} {v}: {len(imgs)} frames in {time.perf_counter() - t0:.0f} s", flush=True)


def load_maps(out: Path, set_name: str, encoder: str, view: str = "orig") -> tuple[np.ndarray, np.ndarray]:
    """(N, C, H, W) float32 maps and (N,) labels."""
    with np.load(map_path(out, set_name, encoder, view)) as d:
        return d["maps"].astype(np.float32), d["labels"]


# ------------------------------------------------------------------ pooling recipes


def _cells(maps: np.ndarray) -> np.ndarray:
    """(N, C, H, W) -> (N, H*W, C)."""
    n, c, h, w = maps.shape
    return maps.reshape(n, c, h * w).transpose(0, 2, 1)


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)


def _border_mask(h: int, w: int) -> np.ndarray:
    m = np.zeros((h, w), bool)
    m[0, :] = m[-1, :] = m[:, 0] = m[:, -1] = True
    return m.reshape(-1)


def _centre_mask(h: int, w: int) -> np.ndarray:
    m = np.zeros((h, w), bool)
    m[h // 2 - 1 : h // 2 + 2, w // 2 - 1 : w // 2 + 2] = True
    return m.reshape(-1)


def weights_of(maps: np.ndarray, rule: str) -> np.ndarray:
    """(N, H*W) non-negative cell weights of one foreground rule (each from the frame's own map):

    - ``norm``: the cell's activation norm (L2 over channels);
    - ``crow``: CroW's spatial weight (Kalantidis et al. 2016, a = 2, b = 2): the channel sum S,
      (S / ||S||_2) ** (1/2);
    - ``scda``: SCDA's mask (Wei et al. 2017): cells whose channel sum is above the frame's mean;
    - ``border``: cosine distance 1 - cos(cell, mean of the 24 border cells), the background estimate;
    - ``contrast``: 1 - cos(cell, the frame's mean cell): how much a cell differs from the frame as a whole;
    - ``centre``: cos(cell, mean of the centre 3 x 3 cells), floored at 0.
    """
    h, w = maps.shape[2:]
    x = _cells(maps)
    if rule == "norm":
        return np.linalg.norm(x, axis=2)
    s = x.sum(axis=2)
    if rule == "crow":
        return np.sqrt(s / np.maximum(np.linalg.norm(s, axis=1, keepdims=True), 1e-12))
    if rule == "scda":
        return (s > s.mean(axis=1, keepdims=True)).astype(np.float32)
    u = _unit(x)
    if rule == "border":
        b = _unit(x[:, _border_mask(h, w)].mean(axis=1))
        return np.maximum(1.0 - np.einsum("npc,nc->np", u, b), 0.0)
    if rule == "contrast":
        m = _unit(x.mean(axis=1))
        return np.maximum(1.0 - np.einsum("npc,nc->np", u, m), 0.0)
    if rule == "centre":
        m = _unit(x[:, _centre_mask(h, w)].mean(axis=1))
        return np.maximum(np.einsum("npc,nc->np", u, m), 0.0)
    raise SystemExit(f"unknown weight rule {rule}")


def pool(maps: np.ndarray, recipe: str) -> np.ndarray:
    """(N, C) features of a recipe: ``avg``, ``gem3``, ``<rule>`` (weighted average), ``<rule>-gem3``
    (weighted generalised mean), ``a+b`` (the recipes a and b, each L2-normalised, summed), ``unit`` (the
    average L2-normalised: the scale control of ``a+b``)."""
    x = _cells(maps)
    if recipe == "avg":
        return x.mean(axis=1)
    if recipe == "gem3":
        return np.power(np.power(np.maximum(x, 1e-6), 3).mean(axis=1), 1 / 3)
    if recipe == "unit":
        return _unit(x.mean(axis=1))
    if "+" in recipe:  # the parts, each L2-normalised, summed
        return np.sum([_unit(pool(maps, part)) for part in recipe.split("+")], axis=0)
    rule, _, g = recipe.partition("-")
    w = weights_of(maps, rule)
    w = w / np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    if g == "gem3":
        return np.power(np.einsum("np,npc->nc", w, np.power(np.maximum(x, 1e-6), 3)), 1 / 3)
    return np.einsum("np,npc->nc", w, x)


# ------------------------------------------------------------------ evaluation


def sampler_for(labels: np.ndarray, ways: int, shots: int, seed: int):
    """The thesis-protocol sampler of ``fastvg evaluate`` over global row indices (its draws: seed and sizes)."""
    from fastvg.fewshot.episodes import EpisodeSampler

    idx = {str(lbl): np.flatnonzero(labels == lbl).reshape(-1, 1) for lbl in sorted(set(labels.tolist()))}
    return EpisodeSampler(idx, ways, shots, 10, seed=seed, protocol="thesis")


def simpleshot_scores(feats: np.ndarray, s_idx: np.ndarray, s_lab: list[str], q_idx: np.ndarray):
    """(classes, (n_query, n_classes) cosines): the product's prototype head, centred on the support mean."""
    s = feats[s_idx]
    mean = s.mean(axis=0)
    classes = sorted(set(s_lab))
    lab = np.array([classes.index(c) for c in s_lab])
    sn = _unit(s - mean)
    protos = _unit(np.stack([sn[lab == k].sum(axis=0) for k in range(len(classes))]))
    return classes, _unit(feats[q_idx] - mean) @ protos.T


def run_cells(
    labels: np.ndarray, episodes: int, score: Callable[[np.ndarray, list[str], np.ndarray], tuple[list, np.ndarray]]
) -> list[float]:
    """Mean accuracy (%) of a scorer on the three target cells, the same episodes for every scorer."""
    out = []
    for ways, shots in CELLS:
        sampler = sampler_for(labels, ways, shots, 0)
        accs = []
        for _ in range(episodes):
            ep = sampler.sample()
            s_idx, q_idx = ep.support[:, 0].astype(int), ep.query[:, 0].astype(int)
            classes, sc = score(s_idx, list(ep.support_labels), q_idx)
            pred = np.asarray(classes)[np.argmax(sc, axis=1)]
            accs.append(np.mean(pred == np.asarray(ep.query_labels)))
        out.append(100 * float(np.mean(accs)))
    return out


def _row(set_name: str, name: str, accs: list[float], base: list[float] | None) -> str:
    cells = "  ".join(f"{a:5.1f}" for a in accs)
    gain = f"  gain {np.mean(accs) - np.mean(base):+5.2f}" if base is not None else ""
    return f"{set_name:14s} {name:22s} {cells}  mean {np.mean(accs):5.1f}{gain}"


def cmd_pool(args: argparse.Namespace) -> None:
    out = Path(args.out)
    for s in args.sets.split(","):
        maps, labels = load_maps(out, s, args.encoder)
        flip = load_maps(out, s, args.encoder, "flip")[0] if args.flip else None
        base = None
        for recipe in ["avg"] + [r for r in args.recipes.split(",") if r != "avg"]:
            feats = pool(maps, recipe)
            if flip is not None:  # the mirror average of the -flip encoders
                feats = (_unit(feats) + _unit(pool(flip, recipe))) / 2
            accs = run_cells(labels, args.episodes, lambda si, sl, qi, f=feats: simpleshot_scores(f, si, sl, qi))
            base = base or accs
            print(_row(s, recipe + (" flip" if args.flip else ""), accs, base), flush=True)


# ------------------------------------------------------------------ DN4


def cell_descriptors(maps: np.ndarray, norm: str) -> np.ndarray:
    """(N, H*W, C) unit cells: ``raw`` (each cell L2-normalised) or ``centred`` (minus the frame's mean cell)."""
    x = _cells(maps)
    if norm == "centred":
        x = x - x.mean(axis=1, keepdims=True)
    return _unit(x).astype(np.float32)


def best_cell_cosines(desc: np.ndarray, chunk: int = 16) -> np.ndarray:
    """(N_query, P, N_support) float16: for each query frame's cell, the best cosine among each frame's cells."""
    n, p, c = desc.shape
    flat = desc.reshape(n * p, c)
    out = np.empty((n, p, n), dtype=np.float16)
    for i in range(0, n, chunk):
        sims = flat[i * p : (i + chunk) * p] @ flat.T  # (chunk*P, N*P)
        out[i : i + chunk] = sims.reshape(-1, p, n, p).max(axis=3).reshape(-1, p, n).astype(np.float16)
    return out


def dn4_scores(best: np.ndarray, s_idx: np.ndarray, s_lab: list[str], q_idx: np.ndarray, classes: list[str]):
    """(n_query, n_classes) image-to-class scores: per query cell the best over the class's support frames,
    averaged over the query's cells."""
    lab = np.array(s_lab)
    sub = best[q_idx][:, :, s_idx].astype(np.float32)  # (nq, P, ns)
    return np.stack([sub[:, :, lab == c].max(axis=2).mean(axis=1) for c in classes], axis=1)


def _zscore(x: np.ndarray) -> np.ndarray:
    return (x - x.mean(axis=1, keepdims=True)) / np.maximum(x.std(axis=1, keepdims=True), 1e-9)


def rerank(global_sc: np.ndarray, local_sc: np.ndarray, topk: int, mode: str) -> np.ndarray:
    """Scores whose argmax is the re-ranked choice: outside the global top-k a label can never win.

    ``dn4``: the local score alone decides among the top-k; ``fused``: the sum of the two scores, each
    standardised over the episode's labels (so neither scale needs a weight)."""
    k = min(topk, global_sc.shape[1])
    top = np.argsort(-global_sc, axis=1)[:, :k]
    inside = np.zeros_like(global_sc, dtype=bool)
    np.put_along_axis(inside, top, True, axis=1)
    combined = local_sc if mode == "dn4" else _zscore(global_sc) + _zscore(local_sc)
    return np.where(inside, combined, -np.inf)


def cmd_dn4(args: argparse.Namespace) -> None:
    out = Path(args.out)
    for s in args.sets.split(","):
        maps, labels = load_maps(out, s, args.encoder)
        avg = pool(maps, args.global_recipe)
        base = run_cells(labels, args.episodes, lambda si, sl, qi, f=avg: simpleshot_scores(f, si, sl, qi))
        print(_row(s, args.global_recipe + " (SimpleShot)", base, None), flush=True)
        for norm in args.norms.split(","):
            t0 = time.perf_counter()
            best = best_cell_cosines(cell_descriptors(maps, norm))
            secs = time.perf_counter() - t0
            for mode in args.modes.split(","):
                for k in [int(t) for t in args.topk.split(",")]:

                    def score(si, sl, qi, mode=mode, k=k, f=avg, best=best):
                        classes, g = simpleshot_scores(f, si, sl, qi)
                        return classes, rerank(g, dn4_scores(best, si, sl, qi, classes), k, mode)

                    accs = run_cells(labels, args.episodes, score)
                    print(_row(s, f"{norm} {mode} top{k}", accs, base) + f"  ({secs:.0f} s cells)", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="/tmp/fastvg-dense")
    ap.add_argument("--root", default="/tmp/sets", help="folder of the photo_sets.py sets")
    ap.add_argument("--sets", default=",".join(SETS))
    ap.add_argument("--encoder", default="efficientnet-lite0")
    ap.add_argument("--episodes", type=int, default=50)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("encode")
    p.add_argument("--views", default="orig")
    p = sub.add_parser("pool")
    p.add_argument("--recipes", default="avg,gem3,norm,crow,scda,border,centre")
    p.add_argument("--flip", action="store_true")
    p = sub.add_parser("dn4")
    p.add_argument("--global-recipe", default="avg")
    p.add_argument("--norms", default="raw,centred")
    p.add_argument("--modes", default="dn4,fused")
    p.add_argument("--topk", default="5")
    args = ap.parse_args()
    {"encode": cmd_encode, "pool": cmd_pool, "dn4": cmd_dn4}[args.cmd](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
