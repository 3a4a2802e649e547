"""`fastvg bench`: where the person waits, measured in one run, each figure beside its baseline.

Figures (SPEC 1 and issue "Speed at the limit"):

- encode ms/image, torch eager vs ONNX Runtime, batch 1 and 32, on real SOTA images;
- recognise ms: one already-encoded frame matched against every learned label
  (the agent's recognise, 5 best), at 10 / 100 / 1,000 / 10,000 labels x 5
  examples, beside a per-example Python loop over every stored feature (what
  KILLE did: compare with every stored image);
- recognise a new frame ms: the same for frames not seen before (encoded, then
  matched), beside encoding such a frame alone;
- learn ms: "This is a/an X." for the 5th example of a new label, from the
  utterance to a model that knows X (the frame already encoded; storing it
  durably included), beside the same utterance answered the way the agent did
  before: a full retrain (every feature reloaded from SQLite, a new head fitted),
  measured as an agent whose head refits on every learn (:class:`RefitEveryLearn`)
  plus the per-example feature reload that followed it then;
  each the median over three new labels;
- cold start s: open the memory and answer the first "what is this?", in
  process and in a fresh process (imports and encoder loading included);
  feature loading beside the per-example path it replaced;
- memory use: resident set size.

Memories are built from real SOTA features: label j takes the 5 images of SOTA
label j mod 20; the first 20 labels keep their real features, later ones are
perturbed copies (a per-label multiplicative perturbation of every dimension
plus a small per-example one), stored with a 32 x 32 thumbnail of the source
image (SOTA: José Miguel Cano Santín, 2019, CC BY 4.0).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from fastvg.agent import Agent, ModelView
from fastvg.config import DEFAULT_ENCODER, DialogueSettings, Settings, default_cache_dir
from fastvg.errors import DatasetError, UnknownEncoderError
from fastvg.fewshot.base import HEADS, Head, HeadBase, create_head
from fastvg.measure import median_ms, peak_rss_mb, rss_mb
from fastvg.memory.imagefolder import scan_imagefolder
from fastvg.memory.labels import normalise_label
from fastvg.memory.store import Memory
from fastvg.progress import bar
from fastvg.vision.cache import FeatureCache, encode_files
from fastvg.vision.encoders import Encoder, feature_key, load_encoder
from fastvg.vision.preprocess import load_image, resize_square

SIZES = (10, 100, 1000, 10000)
QUICK_SIZES = (10, 100)
PER_LABEL = 5
#: New labels taught to time learning (name, SOTA label number of their frames), and the baseline's.
LEARN_LABELS = (("bench object", 7), ("bench thing", 8), ("bench item", 10))
BASELINE_LABELS = (("bench baseline", 9), ("bench control", 11), ("bench reference", 12))
#: The head measured by default: the one whose cost does not grow with retraining (partial_fit).
DEFAULT_BENCH_HEAD = "prototype"
#: Spread of the per-label and per-example perturbations (log scale) of the copied SOTA features.
LABEL_SPREAD = 0.3
EXAMPLE_SPREAD = 0.05


#: The median of repeated runs, in ms (fastvg.measure.median_ms): the bench's timer.
timed = median_ms


def _ratio(baseline: object, value: object) -> float | None:
    """baseline / value, or None unless both are numbers and value is positive."""
    if not isinstance(baseline, int | float) or not isinstance(value, int | float) or value <= 0:
        return None
    return float(baseline) / float(value)


class SotaBank:
    """SOTA's images and their features: 20 labels x the first 20 images of each."""

    def __init__(self, root: Path, encoder: Encoder) -> None:
        tree = scan_imagefolder(root)
        if len(tree.images) < 2:
            raise DatasetError(f"{root} needs at least two label folders for the bench.")
        self.labels = list(tree.images)
        self.paths = [files[:20] for files in tree.images.values()]
        if min(len(p) for p in self.paths) < 2 * PER_LABEL:
            raise DatasetError(f"every label folder of {root} needs at least {2 * PER_LABEL} images for the bench.")
        flat = [p for ps in self.paths for p in ps]
        cache = FeatureCache(default_cache_dir() / "features.sqlite3")
        try:
            feats = encode_files(encoder, flat, cache, desc="encoding SOTA")
        finally:
            cache.close()
        self.features: list[np.ndarray] = []
        start = 0
        for ps in self.paths:
            self.features.append(feats[start : start + len(ps)])
            start += len(ps)

    def frame(self, label: int, i: int) -> np.ndarray:
        """Image i of SOTA label number label (mod the number of labels)."""
        return load_image(self.paths[label % len(self.labels)][i])


def _label_factor(rng_seed: int, j: int, dim: int) -> np.ndarray:
    if j < 20:
        return np.ones(dim, dtype=np.float32)
    rng = np.random.default_rng([rng_seed, j])
    return np.exp(LABEL_SPREAD * rng.standard_normal(dim)).astype(np.float32)


def bench_label(bank: SotaBank, j: int) -> str:
    """Name of label j of a bench memory: the SOTA label itself for the first 20, then numbered copies."""
    src = j % len(bank.labels)
    return bank.labels[src] if j < len(bank.labels) else f"{bank.labels[src]}_{j:05d}"


def bench_settings(encoder: Encoder, head: str = DEFAULT_BENCH_HEAD) -> Settings:
    """The settings the bench's agents run (its memories are left fitted for them)."""
    return Settings(encoder=encoder.name, head=head, dialogue=DialogueSettings())


def build_memory(
    directory: Path, bank: SotaBank, n_labels: int, encoder: Encoder, seed: int = 0, head: str = DEFAULT_BENCH_HEAD
) -> None:
    """A memory of n_labels x PER_LABEL examples made from (perturbed copies of) SOTA features.

    It is left as an import leaves a memory (Agent.import_folder): the region
    views the region model reads are stored with their examples (Agent.stored_views,
    encoded from the stored thumbnails), and an agent with the bench's settings
    is built on it once at the end, as an open would: that writes its feature
    snapshot (large memories), its confidence model and its view choice, so the
    bench's cold start opens a memory that has been used before.
    """
    encoder_name = feature_key(encoder)
    dim = bank.features[0].shape[1]
    thumbs = [[resize_square(load_image(p), 32) for p in ps[:PER_LABEL]] for ps in bank.paths]
    n_src = len(bank.labels)
    with (
        Agent.open(directory, bench_settings(encoder, head), encoder=encoder, lazy=True) as agent,
        bar(n_labels * PER_LABEL, desc=f"building {n_labels} labels", unit="ex") as pb,
    ):
        views = agent.stored_views(bench_label(bank, j) for j in range(n_labels) for _ in range(PER_LABEL))
        items: list[tuple[np.ndarray, str, str]] = []
        feats: list[dict[str, np.ndarray]] = []
        for j in range(n_labels):
            src = j % n_src
            factor = _label_factor(seed, j, dim)
            rng = np.random.default_rng([seed, j, 1])
            label = bench_label(bank, j)
            for i in range(PER_LABEL):
                vec = bank.features[src][i] * factor
                if j >= n_src:
                    vec = vec * np.exp(EXAMPLE_SPREAD * rng.standard_normal(dim)).astype(np.float32)
                thumb = thumbs[src][i].copy()
                thumb[0, :8] = np.frombuffer(np.int64(j * PER_LABEL + i).tobytes() * 3, dtype=np.uint8).reshape(8, 3)
                items.append((thumb, label, "bench"))
                feats.append({encoder_name: vec.astype(np.float32)})
            if len(items) >= 2000 or j == n_labels - 1:
                for vec, extra in zip(feats, views([f for f, _, _ in items], [lbl for _, lbl, _ in items])):
                    vec.update(extra)
                # the agent is lazy (nothing built yet, nothing to keep in step): the memory takes the rows
                agent.memory.add_many(items, feats)
                pb.update(len(items))
                items, feats = [], []
        agent.retrain()


def bench_query(bank: SotaBank, j: int, seed: int = 0) -> np.ndarray:
    """Features of an untaught SOTA image (number 10) as label j would see it: its source's, perturbed like j."""
    src = j % len(bank.labels)
    return (bank.features[src][2 * PER_LABEL] * _label_factor(seed, j, bank.features[0].shape[1])).astype(np.float32)


def measure_encoders(bank: SotaBank, repeats: int) -> dict[str, object]:
    """ms/image of torch eager and ONNX Runtime at batch 1 and 32, on 32 real SOTA images."""
    frames = [bank.frame(j, i) for i in range(2) for j in range(16)]
    out: dict[str, object] = {}
    backends = ["torch", "onnx"]
    for backend in backends:
        try:
            enc = load_encoder(DEFAULT_ENCODER, backend=backend)
        except (ImportError, UnknownEncoderError):  # torch missing, or an encoder with no torch twin (int8)
            out[f"encode_{backend}_available"] = False
            continue
        batch = timed(partial(enc.encode, frames), repeats) / len(frames)
        single = timed(partial(enc.encode, frames[:1]), max(3, repeats * 3))
        suffix = "_torch" if backend == "torch" else ""
        out[f"encode_ms_per_image_batch32{suffix}"] = batch
        out[f"encode_ms_single_frame{suffix}"] = single
    out["encode_speedup_batch32"] = _ratio(
        out.get("encode_ms_per_image_batch32_torch"), out.get("encode_ms_per_image_batch32")
    )
    out["encode_speedup_single_frame"] = _ratio(
        out.get("encode_ms_single_frame_torch"), out.get("encode_ms_single_frame")
    )
    return out


def _legacy_feature_load(mem: Memory, encoder: Encoder) -> tuple[np.ndarray, list[str]]:
    """The feature load the agent did before: every Example, features fetched 500 hashes at a time, stacked."""
    exs = mem.examples()
    found = mem.features.get_many(feature_key(encoder), [e.image_sha256 for e in exs])
    return np.stack([found[e.image_sha256] for e in exs]), [e.label for e in exs]


class RefitEveryLearn:
    """A head that hides its partial_fit: the agent fits a new one from scratch on every learn (the baseline).

    It wraps the head registered as ``inner`` (same parameters and seed), so
    its fits and predictions are that head's.
    """

    supports_partial_fit = False

    def __init__(self, inner: str = DEFAULT_BENCH_HEAD, seed: int = 0, **params: object) -> None:
        self._head: Head = create_head(inner, seed=seed, **params)

    def fit(self, features: np.ndarray, labels: Sequence[str]) -> RefitEveryLearn:
        self._head.fit(features, labels)
        self.classes_ = self._head.classes_
        return self

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        return self._head.predict_proba(features)


#: The baseline's head name (registered when the bench runs, so it is not offered anywhere else).
REFIT_HEAD = "bench-refit-every-learn"


def _per_example_loop(x: np.ndarray, labels: Sequence[str], q: np.ndarray) -> str:
    """KILLE's way: compare the frame with every stored example in turn, keep the best."""
    qn = q / np.linalg.norm(q)
    best, best_label = -2.0, ""
    for row, label in zip(x, labels):
        c = float(row @ qn) / float(np.linalg.norm(row))
        if c > best:
            best, best_label = c, label
    return best_label


_COLD_START_SCRIPT = """
import sys, time, json
t0 = time.perf_counter()
from fastvg import Agent, Settings
from fastvg.vision.preprocess import load_image
frame = load_image(sys.argv[2])
with Agent.open(sys.argv[1], Settings(head=sys.argv[3])) as agent:
    reply = agent.respond("what is this?", frame)
print(json.dumps({"s": time.perf_counter() - t0, "text": reply.text}))
"""


def _distinct_frames(frame: np.ndarray, n: int) -> list[np.ndarray]:
    """n copies of a frame, each with one pixel changed: new frames to the agent's recent-frame cache."""
    out = []
    for i in range(n):
        f = frame.copy()
        f.reshape(-1)[i % f.size] ^= 1 + i // f.size
        out.append(f)
    return out


def _time_learning(agent: Agent, bank: SotaBank, name: str, src: int) -> tuple[float, str]:
    """Teach a new label PER_LABEL frames of SOTA label src; ms from the last utterance to the reply, and the reply.

    The last frame is seen (encoded) first, as after "what is this?", so only learning is timed.
    """
    frames = [bank.frame(src, 2 * PER_LABEL + 2 + i) for i in range(PER_LABEL)]
    for f in frames[:-1]:
        agent.respond(f"This is a {name}.", f)
    agent.recognise(frames[-1])
    t0 = time.perf_counter()
    reply = agent.respond(f"This is a {name}.", frames[-1])
    return (time.perf_counter() - t0) * 1000, reply.text


def _time_legacy_learning(agent: Agent, bank: SotaBank, name: str, src: int) -> float:
    """ms of a learn as the agent did it before: store, fit a new head (RefitEveryLearn), reload every feature.

    The reload is timed after the reply (what the old retrain read first): the
    agent's bulk load has replaced it, so it is done here as it was, per example,
    with the copy of the learned labels' rows the old retrain fitted on.
    """
    ms, _ = _time_learning(agent, bank, name, src)
    t0 = time.perf_counter()
    x, labels = _legacy_feature_load(agent.memory, agent.encoder)
    wanted = set(agent.learned_labels())
    _ = x[np.fromiter((lbl in wanted for lbl in labels), dtype=bool, count=len(labels))]
    return ms + (time.perf_counter() - t0) * 1000


def _gate_difference(model: ModelView, queries: np.ndarray) -> float | None:
    """Largest difference in any score between the head's open-set gate (the best-ranked labels only)
    and the same gate over every label, on these queries (None for heads without that option).

    The exact gate is a clone of the head with ``gate_candidates=None`` fitted on the same support.
    """
    head = model.head
    if not isinstance(head, HeadBase) or head.get_params().get("gate_candidates") is None:
        return None
    learned = set(model.labels)
    rows = [i for i, lbl in enumerate(model.support_labels) if lbl in learned]
    exact = head.clone(gate_candidates=None).fit(model.support[rows], [model.support_labels[i] for i in rows])
    return float(np.abs(model.predict_proba(queries) - exact.predict_proba(queries)).max())


def measure_size(
    directory: Path, n_labels: int, bank: SotaBank, encoder: Encoder, head: str, repeats: int, in_new_process: bool
) -> dict[str, object]:
    """Cold start, recognise and learn at one memory size, each beside its baseline."""
    res: dict[str, object] = {}
    settings = bench_settings(encoder, head)
    probe = bank.frame(3, 2 * PER_LABEL + 1)
    if in_new_process:
        t0 = time.perf_counter()
        done = subprocess.run(
            [sys.executable, "-c", _COLD_START_SCRIPT, str(directory), str(bank.paths[3][2 * PER_LABEL + 1]), head],
            capture_output=True,
            text=True,
            check=False,
            env={**os.environ, "FASTVG_PROGRESS": "0"},
        )
        wall = time.perf_counter() - t0
        if done.returncode == 0:
            res["cold_start_process_s"] = wall
            res["cold_start_process_reply"] = json.loads(done.stdout.strip().splitlines()[-1])["text"]
        else:
            res["cold_start_process_error"] = done.stderr.strip().splitlines()[-1:] or ["failed"]
    with Memory.open(directory, readonly=True) as mem:
        t0 = time.perf_counter()
        x_new, labels_new, _ = mem.feature_matrix(encoder)
        res["feature_load_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        x_old, labels_old = _legacy_feature_load(mem, encoder)
        res["feature_load_s_baseline"] = time.perf_counter() - t0
        if labels_new != labels_old or not np.array_equal(x_new, x_old):
            raise RuntimeError(f"the bulk and per-example feature loads of {directory} disagree")
    del x_old
    rss_before = rss_mb()
    t0 = time.perf_counter()
    agent = Agent.open(directory, settings, encoder=encoder)
    try:
        reply = agent.respond("what is this?", probe)
        res["cold_start_s"] = time.perf_counter() - t0
        res["cold_start_reply"] = reply.text
        res["rss_mb_agent"] = rss_mb() - rss_before

        # recognise: the frame is encoded once; the match is what grows with the memory
        model = agent.model
        if model.head is None:
            raise RuntimeError(f"the agent on {directory} learned nothing")
        picked = range(0, n_labels, max(1, n_labels // 20))
        queries = np.stack([bench_query(bank, j) for j in picked])
        best = model.predict_proba(queries).argmax(axis=1)
        res["recognise_top1"] = float(np.mean([model.classes[b] == bench_label(bank, j) for b, j in zip(best, picked)]))
        res["gate_max_diff"] = _gate_difference(model, queries)
        del model
        agent.recognise(probe)
        res["recognise_ms"] = timed(lambda: agent.recognise(probe, top=5), repeats * 10)
        res["recognise_all_ms"] = timed(lambda: agent.recognise(probe), repeats)
        # a new frame, as from a camera: encoded, then matched; beside encoding it alone, in turn
        n_new = 4 * repeats
        fresh = iter(_distinct_frames(probe, 2 * (n_new + 1)))
        res["recognise_new_frame_ms"] = timed(lambda: agent.recognise(next(fresh), top=5), n_new)
        res["recognise_new_frame_ms_baseline"] = timed(lambda: encoder.encode([next(fresh)]), n_new)
        q = encoder.encode([probe])[0]
        res["recognise_ms_baseline"] = timed(lambda: _per_example_loop(x_new, labels_new, q), 1)

        # learn: four frames of a new label, then the 5th (already encoded) is timed up to the new model;
        # the median over LEARN_LABELS new labels, as the durable write of one frame is noisy
        learned = [_time_learning(agent, bank, name, src) for name, src in LEARN_LABELS]
        res["learn_ms"] = float(np.median([ms for ms, _ in learned]))
        res["learn_reply"] = learned[0][1]
        res["learn_uses_label"] = all(normalise_label(name) in agent.model.classes for name, _ in LEARN_LABELS)
        extra = bank.frame(LEARN_LABELS[0][1], 2 * PER_LABEL + 2 + PER_LABEL)
        agent.recognise(extra)
        t0 = time.perf_counter()
        agent.respond(f"This is a {LEARN_LABELS[0][0]}.", extra)
        res["update_ms"] = (time.perf_counter() - t0) * 1000
    finally:
        agent.close()
    # baseline: the same learning as the agent did it before, a full retrain (every feature reloaded
    # from SQLite, a new head fitted) on every learn; an agent of its own, as the memory allows one
    HEADS.register(REFIT_HEAD, RefitEveryLearn)
    try:
        baseline = Settings(
            encoder=encoder.name, head=REFIT_HEAD, dialogue=settings.dialogue, head_params={"inner": head}
        )
        with Agent.open(directory, baseline, encoder=encoder) as agent:
            res["learn_ms_baseline"] = float(
                np.median([_time_legacy_learning(agent, bank, name, src) for name, src in BASELINE_LABELS])
            )
    finally:
        HEADS.unregister(REFIT_HEAD)
    res["recognise_speedup"] = _ratio(res["recognise_ms_baseline"], res["recognise_ms"])
    res["learn_speedup"] = _ratio(res["learn_ms_baseline"], res["learn_ms"])
    res["feature_load_speedup"] = _ratio(res["feature_load_s_baseline"], res["feature_load_s"])
    return res


def run_bench(
    sota: Path,
    sizes: Sequence[int] = SIZES,
    head: str = DEFAULT_BENCH_HEAD,
    quick: bool = False,
    work_dir: Path | None = None,
) -> dict[str, object]:
    """Every figure of `fastvg bench`, measured in this run; returns one JSON-ready dict."""
    started = time.time()
    rss_start = rss_mb()
    repeats = 1 if quick else 5
    encoder = load_encoder(DEFAULT_ENCODER)
    bank = SotaBank(Path(sota), encoder)
    result: dict[str, object] = {
        "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0], "load_avg": os.getloadavg()[0]},
        "encoder": encoder.name,
        "encoder_backend": getattr(encoder, "backend", "torch"),
        "head": head,
        "quick": quick,
        "per_label": PER_LABEL,
        "sizes": list(sizes),
    }
    result.update(measure_encoders(bank, repeats))
    rss_models = rss_mb()
    per_size: dict[int, dict[str, object]] = {}
    with tempfile.TemporaryDirectory(prefix="fastvg-bench-", dir=work_dir) as tmp:
        for n in sizes:
            directory = Path(tmp) / f"m{n}"
            t0 = time.perf_counter()
            build_memory(directory, bank, n, encoder, head=head)
            build_s = time.perf_counter() - t0
            per_size[n] = measure_size(directory, n, bank, encoder, head, repeats, in_new_process=n == max(sizes))
            per_size[n]["build_s"] = build_s
    keys = (
        "recognise_ms",
        "recognise_ms_baseline",
        "recognise_speedup",
        "recognise_all_ms",
        "recognise_top1",
        "gate_max_diff",
        "recognise_new_frame_ms",
        "recognise_new_frame_ms_baseline",
        "learn_ms",
        "learn_ms_baseline",
        "learn_speedup",
        "update_ms",
        "cold_start_s",
        "feature_load_s",
        "feature_load_s_baseline",
        "feature_load_speedup",
        "rss_mb_agent",
        "build_s",
    )
    for key in keys:
        result[key] = {str(n): per_size[n].get(key) for n in sizes}
    result["learn_uses_label"] = all(bool(per_size[n]["learn_uses_label"]) for n in sizes)
    result["replies"] = {str(n): {k: per_size[n][k] for k in ("cold_start_reply", "learn_reply")} for n in sizes}
    biggest = max(sizes)
    result["cold_start_s_10000"] = per_size[10000]["cold_start_s"] if 10000 in per_size else None
    result["cold_start_largest_labels"] = biggest
    result["cold_start_process_s"] = per_size[biggest].get("cold_start_process_s")
    result["cold_start_process_error"] = per_size[biggest].get("cold_start_process_error")
    examples = biggest * PER_LABEL
    per_image = result.get("encode_ms_per_image_batch32") or result.get("encode_ms_per_image_batch32_torch")
    result["cold_start_s_baseline_reencode_estimate"] = (
        examples * per_image / 1000 if isinstance(per_image, int | float) else None
    )
    result["rss_mb"] = {"start": rss_start, "after_encoders": rss_models, "end": rss_mb(), "peak": peak_rss_mb()}
    result["seconds"] = time.time() - started
    return result


def _fmt(v: object, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if abs(v) >= 100:
            return f"{v:,.0f}"
        return f"{v:.{digits}f}"
    return str(v)


def format_table(r: dict[str, Any]) -> str:
    """The bench result as a markdown table: each figure, its baseline, the ratio baseline / figure."""
    title = (
        f"fastvg bench: {r['encoder']} ({r['encoder_backend']}), head {r['head']}, "
        f"{r['machine']['cpus']} CPUs, load average {r['machine']['load_avg']:.1f}"
    )
    lines = [title, "", "| figure | fastvg | baseline | baseline / fastvg |", "|---|---|---|---|"]

    def row(name: str, value: object, base: object, unit: str, base_name: str) -> None:
        ratio = _ratio(base, value) if isinstance(base, float) and isinstance(value, float) else None
        lines.append(
            f"| {name} | {_fmt(value)} {unit} | {_fmt(base)} {unit} ({base_name}) | "
            f"{_fmt(ratio, 1) + 'x' if ratio else '-'} |"
        )

    row(
        "encode, batch 32, per image",
        r.get("encode_ms_per_image_batch32"),
        r.get("encode_ms_per_image_batch32_torch"),
        "ms",
        "torch eager",
    )
    row(
        "encode, single frame",
        r.get("encode_ms_single_frame"),
        r.get("encode_ms_single_frame_torch"),
        "ms",
        "torch eager",
    )
    per_size = (  # (figure, its key, the baseline's key, unit, what the baseline is), one row per memory size
        ("recognise, {n:,} labels x 5 (5 best)", "recognise_ms", "recognise_ms_baseline", "ms", "per-example loop"),
        (
            "recognise a new frame (encode + match), {n:,} labels",
            "recognise_new_frame_ms",
            "recognise_new_frame_ms_baseline",
            "ms",
            "encoding it alone",
        ),
        ("learn a new label, {n:,} labels known", "learn_ms", "learn_ms_baseline", "ms", "full retrain, as before"),
        ("load features, {n:,} labels x 5", "feature_load_s", "feature_load_s_baseline", "s", "per-example load"),
    )
    for title, key, base_key, unit, base_name in per_size:
        for n in r["sizes"]:
            row(title.format(n=n), r[key][str(n)], r[base_key][str(n)], unit, base_name)
    biggest = r["cold_start_largest_labels"]
    row(
        f"cold start to first answer, {biggest:,} labels, in process",
        r["cold_start_s"][str(biggest)],
        r["cold_start_s_baseline_reencode_estimate"],
        "s",
        "re-encoding every image, estimated",
    )
    row(
        f"cold start to first answer, {biggest:,} labels, new process",
        r["cold_start_process_s"],
        r["cold_start_s_baseline_reencode_estimate"],
        "s",
        "re-encoding every image, estimated",
    )
    rss = r["rss_mb"]
    lines.append(
        f"| memory use (RSS), peak | {_fmt(rss['peak'])} MiB | {_fmt(rss['after_encoders'])} MiB "
        "(after loading both encoders, before any memory) | - |"
    )
    lines += [
        "",
        "recognise top-1 on perturbed untaught SOTA queries: "
        + ", ".join(f"{n:,}: {r['recognise_top1'][str(n)]:.0%}" for n in r["sizes"]),
        "open-set gate over the best-ranked labels vs over every label, "
        "largest score difference on those queries: "
        + ", ".join(f"{n:,}: {_fmt(r['gate_max_diff'].get(str(n)), 6)}" for n in r["sizes"]),
        "Memories: real SOTA features (José Miguel Cano Santín, 2019, CC BY 4.0) and perturbed copies.",
    ]
    return "\n".join(lines)
