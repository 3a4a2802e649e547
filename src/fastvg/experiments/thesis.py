"""The thesis's five experiments (SPEC section 3) as functions that return tables, figures and plots.

Each ``experiment_N(options)`` returns an :class:`~fastvg.experiments.report.ExperimentResult`
whose tables put our numbers beside the thesis's and the difference. Every
accuracy cell holds the single fixed-seed draw (the thesis's protocol: one
fixed support set) and, with ``repeats`` R > 0, the mean and 95% interval of R
further random draws. Head fit ("train") and predict times are measured per
draw; encode times are the measured per-image encode time of the encoder times
the number of support and query images of the setting.

SOTA (Small Objects daTAset): José Miguel Cano Santín (2019), CC BY 4.0.
Omniglot: Lake, Salakhutdinov and Tenenbaum (2015), MIT licence.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from fastvg.config import default_cache_dir
from fastvg.data import find_dataset, get_command
from fastvg.errors import DatasetError, FastvgError
from fastvg.experiments.report import Cell, ExperimentResult, Table, bar_plot, comparison_rows, mean_ci95, pct
from fastvg.fewshot import available_heads, create_head
from fastvg.fewshot.episodes import EpisodeSampler
from fastvg.fewshot.evaluation import evaluate
from fastvg.progress import bar, progress
from fastvg.vision.encoders import Encoder, load_encoder
from fastvg.vision.preprocess import encode_png, load_image

if TYPE_CHECKING:
    from fastvg.fewshot.matching import MatchingNetwork
    from fastvg.vision.conv4 import TrainReport

log = logging.getLogger(__name__)

Setting = tuple[int, int]
SETTINGS: list[Setting] = [(5, 1), (5, 5), (5, 10), (20, 1), (20, 5), (20, 10)]
QUICK_SETTINGS: list[Setting] = [(5, 1), (5, 5), (20, 1)]
SOTA_ENCODERS = ["efficientnet-lite0", "efficientnet-lite1", "efficientnet-lite2"]
#: The thesis's head, trained online (SPEC 2.3); always run, and the one compared with the thesis.
THESIS_HEAD = "matching"
#: Named configurations of registered heads: the thesis's own Matching Network settings
#: (random init, 512-d g and f, 100 epochs) beside our fast default of the same head.
HEAD_VARIANTS: dict[str, tuple[str, dict]] = {
    "matching-thesis": ("matching", {"init": "random", "hidden": 512, "epochs": 100}),
}


def resolve_head(name: str, params: dict | None = None) -> tuple[str, dict]:
    """(registered head name, parameters) of a head name or a HEAD_VARIANTS name; params override."""
    base, preset = HEAD_VARIANTS.get(name, (name, {}))
    return base, {**preset, **(params or {})}


def setting_name(setting: Setting) -> str:
    """(5, 1) -> '5-way 1-shot'."""
    return f"{setting[0]}-way {setting[1]}-shot"


def _row(values: Sequence[float | None], settings: Sequence[Setting] = SETTINGS) -> dict[str, float]:
    return {setting_name(s): v for s, v in zip(settings, values) if v is not None}


#: What bar_plot draws: series name -> column -> a Cell (bar with its interval) or a plain accuracy.
Series = dict[str, dict[str, Cell | float]]


def plot_series(*groups: Mapping[str, Mapping[str, Cell | float]]) -> Series:
    """Rows of Cells and of the thesis's accuracies merged, in order, into one bar_plot series (later wins)."""
    return {name: dict(row) for group in groups for name, row in group.items()}


#: The thesis's numbers (SPEC section 3), by experiment and row; accuracies as fractions, times in seconds.
THESIS: dict[str, dict[str, dict[str, float]]] = {
    "1": {
        "thesis MN": _row([0.960, 0.990, 0.990, 0.710, 0.930, 0.980]),
        "Vinyals et al. 2016": _row([0.981, 0.989, None, 0.938, 0.987, None]),
        "thesis train time": _row([1.40, 3.77, 6.76, 3.25, 11.81, 22.59]),
    },
    "2": {
        "thesis: ImageNet VGG16 + online": _row([0.758, 0.898, 0.988, 0.525, 0.742, 0.826]),
        "Vinyals et al. 2016": _row([0.466, 0.600, None, None, None, None]),
    },
    "3": {
        "VGG16 trained on SOTA only": _row([0.380, 0.560, 0.560, 0.090, 0.135, 0.225]),
        "VGG16 pretrained on ImageNet": _row([0.660, 0.900, 0.940, 0.415, 0.710, 0.865]),
        "encode time": _row([1.12, 1.63, 2.15, 1.41, 1.93, 2.39]),
        "train time": _row([1.43, 3.57, 7.27, 3.26, 12.15, 25.99]),
    },
    "4": {
        "thesis: external images as target": _row([0.711, 0.911, 0.394, 0.600], [(5, 1), (5, 5), (20, 1), (20, 5)]),
        "thesis: SOTA images as target": _row([0.756, 0.867, 0.533, 0.739], [(5, 1), (5, 5), (20, 1), (20, 5)]),
    },
}

#: What the thesis says about Experiment 5 (it gives a figure, no table).
THESIS_EXP5 = (
    "Thesis (Figure 13): most labels need 4 to 5 images; apple, book and stuffed toy reach about 80% "
    "with 3; bottle, box, clothespin and marker never pass 40%. The thesis suspects the unbalanced "
    "support set."
)


@dataclass
class Options:
    """What a run of the experiments may change.

    repeats: random draws per cell besides the fixed one (None: each experiment's default);
    quick: a reduced form for tests (fewer settings, draws and epochs, tiny training);
    data: folder holding sota/ and omniglot/; heads / encoders: None = all registered;
    train_budget_s: seconds allowed for training a Conv-4 from scratch (None: defaults).
    """

    out: Path = Path("experiments-out")
    repeats: int | None = None
    quick: bool = False
    seed: int = 0
    data: Path | None = None
    sota: Path | None = None
    omniglot: Path | None = None
    miniimagenet: Path | None = None
    support_from: Path | None = None
    label_map: Path | None = None
    heads: list[str] | None = None
    encoders: list[str] | None = None
    train_budget_s: float | None = None
    retrain: bool = False
    cache_dir: Path | None = None
    command: str = "fastvg experiment"
    head_params: dict[str, dict] = field(default_factory=dict)

    def sota_dir(self) -> Path:
        """--sota, else sota/ found by fastvg.data.find_dataset (--data, $FASTVG_DATA, ../shared, per-user)."""
        if self.sota:
            p = Path(self.sota)
            if not p.is_dir():
                raise DatasetError(
                    f"SOTA not found at {p}: pass --sota DIR (an ImageFolder tree <label>/<image>), "
                    f"or leave --sota out and fetch SOTA with `{get_command('sota')}`."
                )
            return p
        return find_dataset("sota", self.data)

    def omniglot_dir(self) -> Path:
        """--omniglot, else omniglot/ found by fastvg.data.find_dataset."""
        if self.omniglot:
            p = Path(self.omniglot)
            if not p.exists():
                raise DatasetError(
                    f"Omniglot not found at {p}: pass --omniglot DIR holding images_background and "
                    "images_evaluation (.npz or the official .zip files), or leave --omniglot out "
                    f"and fetch Omniglot with `{get_command('omniglot')}`."
                )
            return p
        return find_dataset("omniglot", self.data)

    def cache(self) -> Path:
        return Path(self.cache_dir) if self.cache_dir else default_cache_dir()

    def n_repeats(self, default: int) -> int:
        if self.repeats is not None:
            return max(0, int(self.repeats))
        return 1 if self.quick else default

    def settings(self, full: Sequence[Setting] = SETTINGS) -> list[Setting]:
        return [s for s in full if s in QUICK_SETTINGS] if self.quick else list(full)

    def head_names(self, thesis_variant: bool = False) -> list[str]:
        """--heads, else every registered head (the thesis head first), plus matching-thesis if asked."""
        if self.heads:
            return list(self.heads)
        if self.quick:
            return ["prototype"]  # no training: reduced runs stay quick on a busy machine
        names = available_heads()
        extra = ["matching-thesis"] if thesis_variant else []
        return [THESIS_HEAD] + extra + [h for h in names if h != THESIS_HEAD]

    def params(self, head: str) -> dict:
        return dict(self.head_params.get(head, {}))


# ---------------------------------------------------------------------------------------------- drawing & scoring

Draw = tuple[np.ndarray, list[str], np.ndarray, list[str]]


@dataclass
class DrawScore:
    """Accuracy of one draw, and the head's fit and predict seconds."""

    accuracy: float
    fit_s: float
    predict_s: float


def score_draw(
    head: str,
    params: dict,
    support_x: np.ndarray,
    support_y: Sequence[str],
    query_x: np.ndarray,
    query_y: Sequence[str],
) -> DrawScore:
    """Fit a fresh head on the support set (online strategy), classify the queries, time both."""
    base, resolved = resolve_head(head, params)
    warm_up(head, params, int(support_x.shape[1]))
    model = create_head(base, **resolved)
    t0 = time.perf_counter()
    model.fit(support_x, list(support_y))
    t1 = time.perf_counter()
    proba = model.predict_proba(query_x)
    t2 = time.perf_counter()
    predicted = np.asarray(model.classes_)[np.argmax(proba, axis=1)]
    return DrawScore(float(np.mean(predicted == np.asarray(query_y))), t1 - t0, t2 - t1)


def run_cell(
    draw: Callable[[np.random.Generator], Draw], scorer: Callable[[Draw], DrawScore], seed: int, repeats: int, pb=None
) -> Cell:
    """The fixed draw (rng(seed)) and `repeats` random draws (rng(seed + 1 + r)), scored into a Cell."""
    scores = []
    for r in range(repeats + 1):
        scores.append(scorer(draw(np.random.default_rng(seed if r == 0 else seed + 1 + r))))
        if pb is not None:
            pb.update(1)
    return Cell(
        fixed=scores[0].accuracy,
        repeats=[s.accuracy for s in scores[1:]],
        train_s=float(np.mean([s.fit_s for s in scores])),
        predict_s=float(np.mean([s.predict_s for s in scores])),
    )


def head_scorer(head: str, params: dict) -> Callable[[Draw], DrawScore]:
    """score_draw bound to one head."""
    return lambda d: score_draw(head, params, *d)


def episodic_cell(
    background: dict[str, np.ndarray],
    evaluation: dict[str, np.ndarray],
    setting: Setting,
    queries: int,
    repeats: int,
    seed: int,
    episodes: int,
    head: str = THESIS_HEAD,
) -> Cell:
    """The episodic strategy: meta-train the head on background episodes, evaluate it untouched on new labels."""
    from fastvg.fewshot.strategies import train_episodic_head

    t = time.perf_counter()
    trained = train_episodic_head(
        head, background, ways=setting[0], shots=setting[1], queries=5, episodes=episodes, seed=seed
    )
    meta_s = time.perf_counter() - t
    res = evaluate(
        evaluation,
        ways=setting[0],
        shots=setting[1],
        queries=queries,
        episodes=repeats + 1,
        seed=seed,
        head=lambda: trained,
    )
    accs = list(res.accuracies)
    return Cell(fixed=accs[0], repeats=accs[1:], train_s=meta_s, predict_s=res.predict_ms / 1000.0)


# ---------------------------------------------------------------------------------------------- features of folders


def image_folder(root: Path) -> dict[str, list[Path]]:
    """An ImageFolder tree (<label>/<image>) as label -> image paths (natural order); labels sorted."""
    from fastvg.experiments.datasets import imagefolder_paths

    return {label: files for label, files in sorted(imagefolder_paths(root).items()) if files}


def folder_features(
    encoder: Encoder, tree: dict[str, list[Path]], cache_dir: Path, use_cache: bool = True
) -> dict[str, np.ndarray]:
    """label -> (n_images, dim) features, through the on-disk feature cache (keyed by encoder and pixels)."""
    from fastvg.vision.cache import FeatureCache, encode_files

    paths = [p for files in tree.values() for p in files]
    cache = FeatureCache(cache_dir / "features.sqlite3") if use_cache else None
    try:
        feats = encode_files(encoder, paths, cache, desc=f"encoding with {encoder.name}")
    finally:
        if cache is not None:
            cache.close()
    out, start = {}, 0
    for label, files in tree.items():
        out[label] = feats[start : start + len(files)]
        start += len(files)
    return out


def encode_seconds_per_image(encoder: Encoder, images: Sequence[np.ndarray]) -> float:
    """Measured wall time of encoding these images (not cached), per image."""
    encoder.encode(list(images[:1]))  # warm-up
    t = time.perf_counter()
    encoder.encode(list(images))
    return (time.perf_counter() - t) / max(len(images), 1)


# ---------------------------------------------------------------------------------------------- SOTA protocol


@dataclass
class SotaSplit:
    """The fixed query split of the thesis protocol: per label, 10 query images; the rest is the support pool."""

    labels: list[str]
    queries: dict[str, np.ndarray]
    pool: dict[str, np.ndarray]


def sota_split(features: dict[str, np.ndarray], seed: int, n_queries: int = 10) -> SotaSplit:
    """The fixed query images of the thesis protocol, exactly as fastvg.fewshot.episodes draws them for a seed."""
    sampler = EpisodeSampler(features, ways=1, shots=1, queries=n_queries, seed=seed, protocol="thesis")
    pool = {lbl: np.setdiff1d(np.arange(len(features[lbl])), q) for lbl, q in sampler.query_pool.items()}
    return SotaSplit(list(sampler.labels), dict(sampler.query_pool), pool)


_WARM: set[tuple[str, int]] = set()


def warm_up(head: str, params: dict, dim: int) -> None:
    """Fit the head once on a throw-away support set, so one-off costs (imports, first kernels) stay out of timings."""
    if (head, dim) in _WARM:
        return
    base, resolved = resolve_head(head, params)
    x = np.random.default_rng(0).random((6, dim), dtype=np.float32)
    create_head(base, **resolved).fit(x, ["a", "a", "b", "b", "c", "c"]).predict_proba(x)
    _WARM.add((head, dim))


def evaluate_cell(
    features: dict[str, np.ndarray],
    setting: Setting,
    queries: int,
    repeats: int,
    seed: int,
    head: str,
    params: dict,
    protocol: str = "standard",
) -> Cell:
    """One cell through fastvg.fewshot.evaluation.evaluate: episode 0 is the fixed draw, 1..R the repeats."""
    base, resolved = resolve_head(head, params)
    warm_up(head, params, int(next(iter(features.values())).shape[1]))
    res = evaluate(
        features,
        ways=setting[0],
        shots=setting[1],
        queries=queries,
        episodes=repeats + 1,
        seed=seed,
        head=base,
        head_params=resolved,
        protocol=protocol,
    )
    accs = list(res.accuracies)
    return Cell(fixed=accs[0], repeats=accs[1:], train_s=res.fit_ms / 1000.0, predict_s=res.predict_ms / 1000.0)


# ---------------------------------------------------------------------------------------------- Experiment 1


def experiment_1(opts: Options) -> ExperimentResult:
    """Omniglot: conv4-omniglot trained on the background split; online strategy on evaluation characters."""
    from fastvg.experiments import omniglot as og

    start = time.perf_counter()
    result = ExperimentResult(1, "Omniglot (Conv-4 trained here on the background split)", opts.command)
    budget = opts.train_budget_s if opts.train_budget_s is not None else (10.0 if opts.quick else 1200.0)
    report: TrainReport | None
    if opts.quick:
        background = og.load_omniglot(opts.omniglot_dir(), "background", limit=30)
        encoder, report = og.train_omniglot_encoder(
            background, time_budget_s=budget, max_epochs=2, seed=opts.seed, save=False
        )
    else:
        encoder, report = og.omniglot_encoder(
            opts.omniglot_dir(), time_budget_s=budget, retrain=opts.retrain, cache_dir=opts.cache(), seed=opts.seed
        )
    meta = encoder.meta
    result.notes.append(
        f"Encoder conv4-omniglot: {meta.get('data')}; {meta.get('epochs')} epochs ({meta.get('steps')} steps) in "
        f"{meta.get('train_seconds')} s (budget {meta.get('time_budget_s')} s), CPU, batch {meta.get('batch_size')}, "
        f"train accuracy over the last epoch's batches {pct(meta.get('train_accuracy'))}; "
        + ("trained in this run." if report else f"reused from the cache (sha256 {encoder.sha256[:12]}…).")
    )
    evaluation = og.load_omniglot(opts.omniglot_dir(), "evaluation", limit=40 if opts.quick else None)
    t = time.perf_counter()
    # an (n, 28, 28) uint8 array is a sequence of images; Conv4Encoder converts it in one go
    feats = encoder.encode(cast(Sequence[np.ndarray], evaluation.images.reshape(-1, *evaluation.images.shape[2:])))
    per_image = (time.perf_counter() - t) / feats.shape[0]
    feats = feats.reshape(len(evaluation), evaluation.images.shape[1], -1)
    n_queries = 10
    by_char = {name: feats[c] for c, name in enumerate(evaluation.names)}
    settings = opts.settings()
    columns = [setting_name(s) for s in settings]
    repeats = opts.n_repeats(10)
    heads = opts.head_names(thesis_variant=True)
    cells: dict[str, dict[str, Cell]] = {}
    with bar(len(heads) * len(settings), desc="experiment 1", unit="cell") as pb:
        for head in heads:
            row = cells.setdefault(f"conv4-omniglot + {head} (online)", {})
            for s in settings:
                cell = evaluate_cell(by_char, s, n_queries, repeats, opts.seed, head, opts.params(head))
                cell.encode_s = per_image * s[0] * (s[1] + n_queries)
                row[setting_name(s)] = cell
                pb.update(1)
    meta_episodes = 30 if opts.quick else 1000
    background = og.load_omniglot(opts.omniglot_dir(), "background", limit=30 if opts.quick else None)
    bg = encoder.encode(cast(Sequence[np.ndarray], background.images.reshape(-1, *background.images.shape[2:])))
    bg = bg.reshape(len(background), background.images.shape[1], -1)
    bg_by_char = {name: bg[c] for c, name in enumerate(background.names)}
    row = cells.setdefault(f"conv4-omniglot + {THESIS_HEAD} (episodic: meta-trained on background)", {})
    for s in progress(settings, desc="experiment 1, episodic", unit="setting"):
        cell = episodic_cell(bg_by_char, by_char, s, n_queries, repeats, opts.seed, meta_episodes)
        cell.encode_s = per_image * s[0] * (s[1] + n_queries)
        row[setting_name(s)] = cell
    result.notes.append(
        f"Episodic rows: the head meta-trained on {meta_episodes} episodes of the same n-way "
        "k-shot from background characters (5 queries per label), one model per setting, then "
        "applied to evaluation characters with no further training; train time = meta-training."
    )
    thesis = THESIS["1"]
    table = Table(
        "Omniglot, evaluation characters, 10 queries per label",
        columns,
        note=f"Cells: mean ± 95% interval over {repeats} random draws (fixed: the seed-{opts.seed} draw). "
        "Thesis: its MN, online strategy, one draw.",
    )
    for model, row in cells.items():
        table.rows += comparison_rows(model, row, columns, thesis["thesis MN"], "thesis MN")
    table.rows.append(
        ("Vinyals et al. 2016 (episodic, end-to-end)", [pct(thesis["Vinyals et al. 2016"].get(c)) for c in columns])
    )
    table.rows.append(("thesis train time", [f"{thesis['thesis train time'][c]:.2f} s" for c in columns]))
    result.tables.append(table)
    result.figures = {
        "cells": cells,
        "thesis": thesis,
        "encoder": meta,
        "encode_s_per_image": per_image,
        "repeats": repeats,
        "seed": opts.seed,
        "queries_per_label": n_queries,
    }
    series = plot_series(cells, {"thesis MN": thesis["thesis MN"]})
    result.plots.append(str(bar_plot(opts.out / "experiment1.png", "Experiment 1: Omniglot", columns, series)))
    result.seconds = time.perf_counter() - start
    return result


# ---------------------------------------------------------------------------------------------- Experiment 3


def _placeholders(tree: dict[str, list[Path]]) -> dict[str, np.ndarray]:
    """Zero 'features' with one row per image: enough for the samplers, which only count rows."""
    return {label: np.zeros((len(files), 1), dtype=np.float32) for label, files in tree.items()}


def _sota_tree(opts: Options, result: ExperimentResult, dedupe: bool = True, least: int = 1) -> dict[str, list[Path]]:
    """SOTA's images per label, without exact duplicates unless dedupe is False; either way noted in result.

    Without duplicates no query can repeat a support image. Experiment 3 keeps
    them: the thesis protocol's 20-way 10-shot needs 20 images of every label.
    Another tree given as --sota may hold less: labels with fewer than least
    usable images, unusable images and what the tree's reading left out are
    left out and noted (DatasetError when fewer than two labels are left).
    """
    from fastvg.experiments.datasets import load_imagefolder
    from fastvg.memory.imagefolder import describe_left_out

    data = load_imagefolder(opts.sota_dir(), SOTA_ENCODERS[0], cache_dir=opts.cache())
    small = {lbl: len(files) for lbl, files in data.paths.items() if len(files) < least}
    if small:
        result.notes.append(
            f"Left out, fewer than {least} usable images: " + ", ".join(f"{k} ({n})" for k, n in small.items()) + "."
        )
        data = data.subset([lbl for lbl in data.labels if lbl not in small])
        if len(data.labels) < 2:
            raise DatasetError(f"{data.root} has fewer than 2 labels with at least {least} usable images.")
    result.notes += [f"Left out of {data.root}: {line.rstrip('.')}." for line in describe_left_out(data.left_out)]
    if data.unusable:
        result.notes.append(f"Unusable images left out: {'; '.join(why.rstrip('.') for _, why in data.unusable)}.")
    if not data.duplicates:
        return data.paths
    names = ", ".join(f"{p.parent.name}/{p.name}" for p in data.duplicates)
    if dedupe:
        result.notes.append(f"Left out as exact duplicates of another image of the same label: {names}.")
        return data.paths
    result.notes.append(
        f"Kept, as in the thesis, so that every label has 20 images: {names}, an exact duplicate of "
        "another image of its label (a query may then repeat a support image: at most 1 of the "
        "setting's queries)."
    )
    return {lbl: files for lbl, files in image_folder(opts.sota_dir()).items() if lbl in data.paths}


def train_sota_encoder(
    tree: dict[str, list[Path]], split: SotaSplit, budget_s: float, seed: int, max_epochs: int = 200
) -> tuple[Encoder, dict]:
    """conv4-sota: a Conv-4 (RGB, 84 x 84) trained from scratch on SOTA's support pools only (never the queries)."""
    from fastvg.vision import conv4

    spec = conv4.CONV4_SPECS["conv4-sota"]
    images, labels = [], []
    for j, label in enumerate(split.labels):
        for i in split.pool[label]:
            images.append(load_image(tree[label][int(i)]))
            labels.append(j)
    raw = conv4.conv4_input(images, 3, spec.input_size, [0.0] * 3, [1.0] * 3)
    mean = raw.mean(axis=(0, 2, 3)).tolist()
    std = (raw.std(axis=(0, 2, 3)) + 1e-6).tolist()
    x = (raw - np.float32(mean).reshape(1, 3, 1, 1)) / np.float32(std).reshape(1, 3, 1, 1)

    def augment(batch: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = batch.copy()
        flip = rng.random(len(batch)) < 0.5
        out[flip] = out[flip, :, :, ::-1]
        pad = 8
        padded = np.pad(out, ((0, 0), (0, 0), (pad, pad), (pad, pad)), mode="reflect")
        s = batch.shape[-1]
        for i, (dy, dx) in enumerate(rng.integers(0, 2 * pad + 1, size=(len(batch), 2))):
            out[i] = padded[i, :, dy : dy + s, dx : dx + s]
        return out

    net, _report, meta = conv4.train_conv4(
        x,
        np.asarray(labels),
        channels=3,
        time_budget_s=budget_s,
        max_epochs=max_epochs,
        batch_size=32,
        seed=seed,
        augment=augment,
        desc="training conv4-sota",
    )
    meta.update({"mean": mean, "std": std, "data": f"SOTA support pools ({len(images)} images, queries excluded)"})
    return conv4.Conv4Encoder.from_model(spec, net, meta), meta


def experiment_3(opts: Options) -> ExperimentResult:
    """SOTA: every encoder x every head (online), plus a Conv-4 trained on SOTA only."""
    start = time.perf_counter()
    result = ExperimentResult(3, "SOTA baseline (thesis protocol: 10 fixed query images per label)", opts.command)
    tree = _sota_tree(opts, result, dedupe=False)
    labels = list(tree)
    split = sota_split(_placeholders(tree), opts.seed)
    settings = opts.settings()
    columns = [setting_name(s) for s in settings]
    repeats = opts.n_repeats(3)
    heads = opts.head_names(thesis_variant=True)
    encoders = opts.encoders or (SOTA_ENCODERS[:1] if opts.quick else SOTA_ENCODERS)
    sample = [load_image(tree[labels[0]][i]) for i in range(min(8, len(tree[labels[0]])))]
    cells: dict[str, dict[str, dict[str, Cell]]] = {}
    timing: dict[str, float] = {}
    total = (len(encoders) * len(heads) + 1) * len(settings)
    with bar(total, desc="experiment 3", unit="cell") as pb:
        for enc_name in encoders:
            encoder = load_encoder(enc_name)
            feats = folder_features(encoder, tree, opts.cache())
            timing[enc_name] = encode_seconds_per_image(encoder, sample)
            for head in heads:
                if head == "matching-thesis" and enc_name != encoders[0]:
                    continue  # the slow thesis configuration once, on the first encoder
                row = cells.setdefault(enc_name, {}).setdefault(f"{enc_name} + {head}", {})
                for s in settings:
                    cell = evaluate_cell(feats, s, 10, repeats, opts.seed, head, opts.params(head), "thesis")
                    cell.encode_s = timing[enc_name] * s[0] * (s[1] + 10)
                    row[setting_name(s)] = cell
                    pb.update(1)
        budget = opts.train_budget_s if opts.train_budget_s is not None else (5.0 if opts.quick else 120.0)
        scratch, meta = train_sota_encoder(tree, split, budget, opts.seed, max_epochs=3 if opts.quick else 200)
        feats = folder_features(scratch, tree, opts.cache(), use_cache=False)
        timing["conv4-sota"] = encode_seconds_per_image(scratch, sample)
        row = cells.setdefault("conv4-sota", {}).setdefault(f"conv4-sota + {THESIS_HEAD}", {})
        for s in settings:
            cell = evaluate_cell(feats, s, 10, repeats, opts.seed, THESIS_HEAD, opts.params(THESIS_HEAD), "thesis")
            cell.encode_s = timing["conv4-sota"] * s[0] * (s[1] + 10)
            row[setting_name(s)] = cell
            pb.update(1)
    thesis = THESIS["3"]
    note = (
        f"Cells: mean ± 95% interval over {repeats} random support draws (fixed: the seed-{opts.seed} draw); "
        "queries: the same 10 images per label in every draw. Thesis: VGG16, its MN, one draw."
    )
    for enc_name, rows in cells.items():
        ref_name = "VGG16 trained on SOTA only" if enc_name == "conv4-sota" else "VGG16 pretrained on ImageNet"
        table = Table(f"SOTA, encoder {enc_name}", columns, note=note)
        for model, row in rows.items():
            table.rows += comparison_rows(model, row, columns, thesis[ref_name], f"thesis ({ref_name})")
        if enc_name != "conv4-sota":
            table.rows.append(("thesis encode time", [f"{thesis['encode time'][c]:.2f} s" for c in columns]))
            table.rows.append(("thesis train time", [f"{thesis['train time'][c]:.2f} s" for c in columns]))
        result.tables.append(table)
    result.notes += [
        "SOTA: Small Objects daTAset by José Miguel Cano Santín (2019), CC BY 4.0.",
        f"conv4-sota: same Conv-4 as Experiment 1 on RGB 84 x 84, trained from scratch on the {meta['data']}: "
        f"{meta['epochs']} epochs in {meta['train_seconds']} s (budget {meta['time_budget_s']} s), "
        f"train accuracy {pct(meta['train_accuracy'])}.",
        "Encode time: measured per-image time x (support + query images) of the setting; features are cached.",
    ]
    result.figures = {
        "cells": cells,
        "thesis": thesis,
        "encode_s_per_image": timing,
        "repeats": repeats,
        "seed": opts.seed,
        "conv4_sota": meta,
        "query_split": {k: v.tolist() for k, v in split.queries.items()},
    }
    series = plot_series(
        {m: r for rows in cells.values() for m, r in rows.items() if m.endswith(f"+ {THESIS_HEAD}")},
        {"thesis (VGG16 ImageNet)": thesis["VGG16 pretrained on ImageNet"]},
    )
    result.plots.append(str(bar_plot(opts.out / "experiment3.png", "Experiment 3: SOTA, thesis head", columns, series)))
    best = plot_series({m: r for rows in cells.values() for m, r in rows.items() if m.startswith(encoders[0])})
    if len(best) > 1:
        result.plots.append(
            str(
                bar_plot(
                    opts.out / "experiment3-heads.png", f"Experiment 3: SOTA, {encoders[0]}, every head", columns, best
                )
            )
        )
    result.seconds = time.perf_counter() - start
    return result


# ---------------------------------------------------------------------------------------------- Experiment 2


def generate_miniimagenet_tree(
    sota: Path, out: Path, per_label: int = 20, size: int = 84, splits: Sequence[int] = (8, 4, 8)
) -> Path:
    """A small tree in miniImageNet's layout (images/ + train/val/test.csv), made of SOTA images resized to 84 x 84.

    For testing the loader and the pipeline only; its numbers say nothing about miniImageNet.
    """
    from PIL import Image

    tree = image_folder(sota)
    labels = list(tree)
    if sum(splits) > len(labels):
        raise DatasetError(f"{sota} has {len(labels)} labels; the splits need {sum(splits)}.")
    (out / "images").mkdir(parents=True, exist_ok=True)
    bounds = np.cumsum([0, *splits])
    for s, name in enumerate(("train", "val", "test")):
        lines = ["filename,label"]
        for j, label in enumerate(labels[bounds[s] : bounds[s + 1]]):
            wnid = f"n{bounds[s] + j:08d}"
            for i, path in enumerate(tree[label][:per_label]):
                fname = f"{wnid}{i + 1:08d}.jpg"
                Image.open(path).convert("RGB").resize((size, size)).save(out / "images" / fname, quality=92)
                lines.append(f"{fname},{wnid}")
        (out / f"{name}.csv").write_text("\n".join(lines) + "\n")
    return out


def experiment_2(opts: Options) -> ExperimentResult:
    """miniImageNet: encoder trained on train+val vs ImageNet-pretrained; online strategy on the test split."""
    from fastvg.experiments import miniimagenet as mi
    from fastvg.vision import conv4

    start = time.perf_counter()
    root = opts.miniimagenet or mi.default_miniimagenet_dir()
    result = ExperimentResult(2, "miniImageNet", opts.command)
    splits = mi.load_miniimagenet(root)
    test = splits["test"]
    per_class = 20 if opts.quick else 600
    test_tree = {c: files[:per_class] for c, files in test.files.items()}
    settings = [s for s in opts.settings() if s[0] <= len(test_tree)]
    skipped = [setting_name(s) for s in opts.settings() if s[0] > len(test_tree)]
    columns = [setting_name(s) for s in settings]
    repeats = opts.n_repeats(10)
    n_queries = 10 if not opts.quick else 5
    # encoder trained on train + val from scratch (the thesis's first row), time-bounded
    train_tree = {c: f[:per_class] for sp in ("train", "val") for c, f in splits[sp].files.items()}
    budget = opts.train_budget_s if opts.train_budget_s is not None else (5.0 if opts.quick else 600.0)
    images, labels = [], []
    for j, files in enumerate(train_tree.values()):
        for p in files:
            images.append(load_image(p))
            labels.append(j)
    spec = conv4.Conv4Spec("conv4-miniimagenet", channels=3, input_size=84, trained_by="fastvg experiment 2")
    raw = conv4.conv4_input(images, 3, 84, [0.0] * 3, [1.0] * 3)
    mean, std = raw.mean(axis=(0, 2, 3)).tolist(), (raw.std(axis=(0, 2, 3)) + 1e-6).tolist()
    x = (raw - np.float32(mean).reshape(1, 3, 1, 1)) / np.float32(std).reshape(1, 3, 1, 1)
    net, _report, meta = conv4.train_conv4(
        x,
        np.asarray(labels),
        3,
        time_budget_s=budget,
        max_epochs=2 if opts.quick else 50,
        seed=opts.seed,
        desc="training conv4-miniimagenet",
    )
    meta.update({"mean": mean, "std": std, "data": f"miniImageNet train+val ({len(images)} images)"})
    scratch = conv4.Conv4Encoder.from_model(spec, net, meta)
    encoders: list[tuple[str, Encoder, bool]] = [("conv4 trained on train+val", scratch, False)]
    for name in opts.encoders or SOTA_ENCODERS[:1]:
        encoders.append((f"{name} (ImageNet)", load_encoder(name), True))
    heads = opts.head_names()
    cells: dict[str, dict[str, Cell]] = {}
    meta_tree = {c: f[: 20 if opts.quick else 100] for c, f in splits["train"].files.items()}
    meta_episodes = 30 if opts.quick else 1000
    with bar(len(encoders) * (len(heads) + 1) * len(settings), desc="experiment 2", unit="cell") as pb:
        for enc_label, encoder, cached in encoders:
            feats = folder_features(encoder, test_tree, opts.cache(), use_cache=cached)
            for head in heads:
                row = cells.setdefault(f"{enc_label} + {head} (online)", {})
                for s in settings:
                    row[setting_name(s)] = evaluate_cell(
                        feats, s, n_queries, repeats, opts.seed, head, opts.params(head)
                    )
                    pb.update(1)
            background = folder_features(encoder, meta_tree, opts.cache(), use_cache=cached)
            row = cells.setdefault(f"{enc_label} + {THESIS_HEAD} (episodic: meta-trained on train)", {})
            for s in settings:
                row[setting_name(s)] = episodic_cell(background, feats, s, n_queries, repeats, opts.seed, meta_episodes)
                pb.update(1)
    thesis = THESIS["2"]
    table = Table(
        "miniImageNet test split (Ravi and Larochelle), online and episodic strategies",
        columns,
        note=f"Cells: mean ± 95% interval over {repeats} random episodes of {n_queries} queries per label. "
        f"Episodic rows: the head meta-trained on {meta_episodes} episodes of the same n-way k-shot "
        f"from the train split ({'20' if opts.quick else '100'} images per class), one per setting.",
    )
    for model, row in cells.items():
        table.rows += comparison_rows(
            model,
            row,
            columns,
            thesis["thesis: ImageNet VGG16 + online"],
            "thesis (ImageNet VGG16, online)",
            times=False,
        )
    table.rows.append(("Vinyals et al. 2016", [pct(thesis["Vinyals et al. 2016"].get(c)) for c in columns]))
    result.tables.append(table)
    result.notes += [
        f"Data: {root} ({len(splits['train'].classes)}/{len(splits['val'].classes)}/"
        f"{len(test.classes)} classes in train/val/test).",
        f"Conv-4 trained from scratch on {meta['data']}: {meta['epochs']} epochs in "
        f"{meta['train_seconds']} s (budget {meta['time_budget_s']} s).",
        "The ImageNet-pretrained encoder saw ImageNet images of the test classes in pre-training, as "
        "the thesis's VGG16 did.",
    ]
    if skipped:
        result.notes.append(f"Skipped (the test split has only {len(test_tree)} classes): {', '.join(skipped)}.")
    result.figures = {"cells": cells, "thesis": thesis, "repeats": repeats, "conv4": meta}
    result.plots.append(
        str(
            bar_plot(
                opts.out / "experiment2.png",
                "Experiment 2: miniImageNet",
                columns,
                plot_series(cells, {"thesis": thesis["thesis: ImageNet VGG16 + online"]}),
            )
        )
    )
    result.seconds = time.perf_counter() - start
    return result


# ---------------------------------------------------------------------------------------------- Experiment 4


def augment_image(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One 're-photographed' variant of an RGB image: random crop, flip, colour shift, blur (same size)."""
    import cv2

    h, w = img.shape[:2]
    scale = rng.uniform(0.6, 0.9)
    ch, cw = int(h * scale), int(w * scale)
    y, x = rng.integers(0, h - ch + 1), rng.integers(0, w - cw + 1)
    out = cv2.resize(img[y : y + ch, x : x + cw], (w, h), interpolation=cv2.INTER_LINEAR)
    if rng.random() < 0.5:
        out = out[:, ::-1]
    hsv = cv2.cvtColor(np.ascontiguousarray(out), cv2.COLOR_RGB2HSV).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-12, 12)) % 180
    hsv[..., 1] *= rng.uniform(0.6, 1.4)
    hsv[..., 2] = hsv[..., 2] * rng.uniform(0.7, 1.3) + rng.uniform(-20, 20)
    out = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB)
    sigma = rng.uniform(0.5, 2.0)
    return cv2.GaussianBlur(out, (0, 0), sigma)


def generate_augmented_tree(
    tree: dict[str, list[Path]], split: SotaSplit, out: Path, per_label: int, seed: int
) -> dict[str, list[Path]]:
    """An ImageFolder tree of augmented SOTA images made from the support pools only (never the queries)."""
    rng = np.random.default_rng(seed)
    result: dict[str, list[Path]] = {}
    for label in split.labels:
        folder = out / label
        folder.mkdir(parents=True, exist_ok=True)
        sources = rng.choice(split.pool[label], size=per_label, replace=per_label > len(split.pool[label]))
        result[label] = []
        for j, i in enumerate(sources):
            path = folder / f"{label}_aug{j}.png"
            path.write_bytes(encode_png(augment_image(load_image(tree[label][int(i)]), rng)))
            result[label].append(path)
    return result


def read_label_map(path: Path) -> dict[str, str]:
    """Lines 'external_label,sota_label' (or tab-separated); '#' starts a comment."""
    mapping = {}
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = [p.strip() for p in line.replace("\t", ",").split(",")]
        if len(parts) != 2 or not all(parts):
            raise DatasetError(f"{path}:{n}: expected 'external_label,sota_label', got {line!r}.")
        mapping[parts[0]] = parts[1]
    return mapping


def fit_matching_with_targets(
    params: dict,
    support_x: np.ndarray,
    support_y: Sequence[str],
    target_x: np.ndarray,
    target_y: Sequence[str],
    epochs: int = 10,
):
    """The thesis head trained with another target set: targets (SOTA images) matched against the support.

    The loss is the cross-entropy of each target's label under the softmax of
    its per-label summed cosines with the support (SPEC 2.3; the episode loss of
    fastvg.fewshot.strategies); the head then keeps the support set, as online.
    """
    import torch

    from fastvg.fewshot.strategies import episode_loss

    head_name, head_params = resolve_head(THESIS_HEAD, params)
    head_params = {**head_params, "epochs": 0}
    # resolve_head(THESIS_HEAD) is always the registered "matching" head
    head = cast("MatchingNetwork", create_head(head_name, **head_params))
    module = head.init_module(int(support_x.shape[1]))
    sx = np.ascontiguousarray(support_x, dtype=np.float32)
    tx = np.ascontiguousarray(target_x, dtype=np.float32)
    opt = torch.optim.Adam(module.parameters(), lr=getattr(head, "lr", 1e-3))
    module.train()
    for _ in range(epochs):
        opt.zero_grad()
        loss = episode_loss(module, sx, list(support_y), tx, list(target_y))
        loss.backward()
        opt.step()
    module.train(False)
    return head.fit(sx, list(support_y))


def experiment_4(opts: Options) -> ExperimentResult:
    """Support from another domain, queries from SOTA; training with the external or with SOTA images as target."""
    start = time.perf_counter()
    result = ExperimentResult(4, "Support set from another domain", opts.command)
    tree = _sota_tree(opts, result)
    split = sota_split(_placeholders(tree), opts.seed)
    per_label = 2 if opts.quick else 5
    if opts.support_from:
        external_raw = image_folder(Path(opts.support_from))
        mapping = read_label_map(Path(opts.label_map)) if opts.label_map else {k: k for k in external_raw}
        external: dict[str, list[Path]] = {}
        for ext_label, files in external_raw.items():
            if mapping.get(ext_label) in tree:
                external.setdefault(mapping[ext_label], []).extend(files)
        if not external:
            raise DatasetError(
                f"No label of {opts.support_from} matches a SOTA label; give --label-map FILE "
                "with lines 'external_label,sota_label'."
            )
        result.notes.append(f"Support images from {opts.support_from} ({len(external)} labels matched SOTA's).")
    else:
        gen = opts.out / "sota-augmented"
        external = generate_augmented_tree(tree, split, gen, per_label, opts.seed)
        result.notes.append(
            f"No --support-from tree given: the support set is GENERATED from SOTA by augmentation (random crops, "
            f"flips, colour shifts, blur) of support-pool images, never of query images, into {gen}. This stands "
            "in for the thesis's unpublished SOTA-external internet images and is an easier domain shift."
        )
    labels = [lbl for lbl in split.labels if lbl in external]
    split = SotaSplit(labels, {k: split.queries[k] for k in labels}, {k: split.pool[k] for k in labels})
    encoder_name = (opts.encoders or SOTA_ENCODERS[:1])[0]
    encoder = load_encoder(encoder_name)
    sota_feats = folder_features(encoder, {k: tree[k] for k in labels}, opts.cache())
    ext_feats = folder_features(encoder, {k: external[k] for k in labels}, opts.cache())
    full = [(5, 1), (5, 5), (20, 1), (20, 5)]
    settings = [s for s in opts.settings(full) if s[0] <= len(labels)] if not opts.quick else [(5, 1), (5, 2)]
    columns = [setting_name(s) for s in settings]
    repeats = opts.n_repeats(10)
    heads = opts.head_names()

    def draw_for(setting: Setting, with_targets: bool) -> Callable[[np.random.Generator], Draw]:
        n, k = setting

        def draw(rng: np.random.Generator) -> Draw:
            chosen = sorted(rng.choice(labels, size=n, replace=False)) if n < len(labels) else labels
            sx, sy, qx, qy, tx, ty = [], [], [], [], [], []
            for label in chosen:
                pick = rng.choice(len(ext_feats[label]), size=min(k, len(ext_feats[label])), replace=False)
                sx.append(ext_feats[label][pick])
                sy += [label] * len(pick)
                qx.append(sota_feats[label][split.queries[label]])
                qy += [label] * len(split.queries[label])
                tpick = rng.choice(split.pool[label], size=k, replace=False)
                tx.append(sota_feats[label][tpick])
                ty += [label] * k
            if with_targets:
                return (np.concatenate(sx), sy, np.concatenate(tx), ty), np.concatenate(qx), qy  # type: ignore
            return np.concatenate(sx), sy, np.concatenate(qx), qy

        return draw

    def target_scorer(d) -> DrawScore:
        (sx, sy, tx, ty), qx, qy = d
        t0 = time.perf_counter()
        head = fit_matching_with_targets(opts.params(THESIS_HEAD), sx, sy, tx, ty)
        t1 = time.perf_counter()
        pred = np.asarray(head.classes_)[np.argmax(head.predict_proba(qx), axis=1)]
        return DrawScore(float(np.mean(pred == np.asarray(qy))), t1 - t0, time.perf_counter() - t1)

    cells: dict[str, dict[str, Cell]] = {}
    with bar((len(heads) + 1) * len(settings) * (repeats + 1), desc="experiment 4", unit="draw") as pb:
        for head in heads:
            row = cells.setdefault(f"{encoder_name} + {head}, external images as target", {})
            for s in settings:
                row[setting_name(s)] = run_cell(
                    draw_for(s, False), head_scorer(head, opts.params(head)), opts.seed, repeats, pb
                )
        row = cells.setdefault(f"{encoder_name} + {THESIS_HEAD}, SOTA images as target", {})
        for s in settings:
            row[setting_name(s)] = run_cell(draw_for(s, True), target_scorer, opts.seed, repeats, pb)
    thesis = THESIS["4"]
    table = Table(
        "Support from another domain, queries from SOTA (10 per label)",
        columns,
        note=f"Cells: mean ± 95% interval over {repeats} random draws (fixed: the seed-{opts.seed} draw). "
        "'SOTA images as target': the thesis head trained with k SOTA support-pool images per label "
        "as targets against the external support (only defined for the trained thesis head).",
    )
    for model, row in cells.items():
        ref = (
            "thesis: SOTA images as target" if "SOTA images as target" in model else "thesis: external images as target"
        )
        table.rows += comparison_rows(model, row, columns, thesis[ref], ref, times=False)
    result.tables.append(table)
    result.notes.append("SOTA: Small Objects daTAset by José Miguel Cano Santín (2019), CC BY 4.0.")
    result.figures = {
        "cells": cells,
        "thesis": thesis,
        "repeats": repeats,
        "encoder": encoder_name,
        "support_from": str(opts.support_from) if opts.support_from else "generated",
    }
    result.plots.append(
        str(
            bar_plot(
                opts.out / "experiment4.png",
                "Experiment 4: support from another domain",
                columns,
                plot_series(cells, thesis),
            )
        )
    )
    result.seconds = time.perf_counter() - start
    return result


# ---------------------------------------------------------------------------------------------- Experiment 5


#: Images of each label that experiment 5's supports are drawn from (the new label's queries are the rest).
NEW_LABEL_POOL = 5


def new_label_draw(
    features: dict[str, np.ndarray],
    new: str,
    shots: int,
    known_shots: int,
    rng: np.random.Generator,
    pool_size: int = NEW_LABEL_POOL,
) -> Draw:
    """Support: `shots` images of the new label, `known_shots` of every other; queries: the new label's rest.

    Each label's images are shuffled; its first pool_size form its support pool
    (the new label's queries are all images outside that pool: 15 on SOTA).
    """
    sx, sy = [], []
    queries = None
    for label, f in features.items():
        perm = rng.permutation(len(f))
        take = shots if label == new else known_shots
        sx.append(f[perm[:take]])
        sy += [label] * take
        if label == new:
            queries = f[perm[pool_size:]]
    assert queries is not None
    return np.concatenate(sx), sy, queries, [new] * len(queries)


BALANCED = "balanced (every label x k)"


def experiment_5(opts: Options) -> ExperimentResult:
    """Learning a new label: 1..5 shots of it against 19 known labels with 5 each (and the balanced variant)."""
    start = time.perf_counter()
    result = ExperimentResult(5, "Learning a new label", opts.command)
    # a new label needs its support pool and one query; a known one its 5 shots
    tree = _sota_tree(opts, result, least=NEW_LABEL_POOL + 1)
    encoder_name = (opts.encoders or SOTA_ENCODERS[:1])[0]
    feats = folder_features(load_encoder(encoder_name), tree, opts.cache())
    labels = list(feats)[:3] if opts.quick else list(feats)
    shots_list = [1, 5] if opts.quick else [1, 2, 3, 4, 5]
    repeats = opts.n_repeats(5)
    heads = opts.heads or (["prototype"] if opts.quick else [THESIS_HEAD, "prototype"])
    columns = [f"{s} shot{'s' if s > 1 else ''}" for s in shots_list]
    variants = {"unbalanced (19 known labels x 5)": None, BALANCED: "balanced"}
    cells: dict[str, dict[str, dict[str, Cell]]] = {}
    total = len(heads) * len(variants) * len(labels) * len(shots_list) * (repeats + 1)
    with bar(total, desc="experiment 5", unit="draw") as pb:
        for head in heads:
            for variant, kind in variants.items():
                key = f"{encoder_name} + {head}, {variant}"
                for label in labels:
                    row = cells.setdefault(key, {}).setdefault(label, {})
                    for s, col in zip(shots_list, columns):
                        known = s if kind == "balanced" else 5
                        row[col] = run_cell(
                            partial(new_label_draw, feats, label, s, known),
                            head_scorer(head, opts.params(head)),
                            opts.seed,
                            repeats,
                            pb,
                        )
    for key, by_label in cells.items():
        table = Table(
            f"New-label accuracy on its 15 remaining images: {key}",
            columns,
            note=f"Cells: mean ± 95% interval over {repeats} random draws (fixed: the seed-{opts.seed} "
            "draw); all 20 labels in the support, so chance is 5%.",
        )
        for label, row in by_label.items():
            table.rows += comparison_rows(label, row, columns, None, times=False)
        means = []
        for col in columns:
            m, ci = mean_ci95([by_label[lbl][col].mean for lbl in by_label])
            means.append(pct(m) + ("" if np.isnan(ci) else f" ± {100 * ci:.1f}"))
        table.rows.append(("mean over labels", means))
        result.tables.append(table)
        slug = "balanced" if key.endswith(BALANCED) else "unbalanced"
        head_slug = key.split(" + ")[1].split(",")[0]
        series = plot_series({col: {lbl: by_label[lbl][col] for lbl in by_label} for col in columns})
        result.plots.append(
            str(
                bar_plot(
                    opts.out / f"experiment5-{head_slug}-{slug}.png",
                    f"Experiment 5 ({key}): mean accuracy on the new label",
                    list(by_label),
                    series,
                    error_bars=False,
                )
            )
        )
    result.notes += [THESIS_EXP5, "SOTA: Small Objects daTAset by José Miguel Cano Santín (2019), CC BY 4.0."]
    result.figures = {"cells": cells, "repeats": repeats, "encoder": encoder_name, "thesis": THESIS_EXP5}
    result.seconds = time.perf_counter() - start
    return result


EXPERIMENTS: dict[str, Callable[[Options], ExperimentResult]] = {
    "1": experiment_1,
    "2": experiment_2,
    "3": experiment_3,
    "4": experiment_4,
    "5": experiment_5,
}


def run_experiments(which: str, opts: Options) -> list[ExperimentResult]:
    """Run one experiment ('1'..'5') or 'all' (2 is skipped, with its how-to, when miniImageNet is absent)."""
    from fastvg.experiments.miniimagenet import default_miniimagenet_dir
    from fastvg.experiments.report import write_result

    names = list(EXPERIMENTS) if which == "all" else [which]
    results = []
    for name in names:
        if which == "all" and name == "2" and not (opts.miniimagenet or default_miniimagenet_dir()):
            log.warning("skipping experiment 2: no miniImageNet folder given")
            continue
        try:
            res = EXPERIMENTS[name](opts)
        except FastvgError:
            if which == "all" and name == "2":
                continue
            raise
        write_result(res, opts.out)
        results.append(res)
    return results
