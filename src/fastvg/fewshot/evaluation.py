"""Few-shot evaluation on episodes: the Python API behind `fastvg evaluate`.

    from fastvg.fewshot.evaluation import evaluate
    res = evaluate(features_by_label, ways=20, shots=5, queries=10, episodes=100, seed=0,
                   head="prototype", protocol="thesis")
    res.accuracy, res.ci95, res.fit_ms, res.predict_ms, res.as_dict()

``features_by_label`` maps each label to an (n_items, dim) float array (for an
image folder: :func:`fastvg.experiments.datasets.load_imagefolder`). ``head``
is a registered head name (with ``head_params`` passed to it, plus ``seed``)
or a zero-argument callable returning a fresh head (e.g. a saved episodic
head: ``lambda: load_head(path)``). Each episode's head is fitted on its
support set and scored on its queries; queries are never in the support.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field

import numpy as np

from fastvg.errors import FastvgError
from fastvg.fewshot.base import Head, create_head
from fastvg.fewshot.episodes import EpisodeSampler
from fastvg.progress import progress

HeadSpec = str | Callable[[], Head]


@dataclass(frozen=True)
class EvaluationResult:
    """Mean top-1 accuracy over episodes with its 95% confidence interval (normal approximation).

    fit_ms / predict_ms: mean milliseconds per episode to fit the head on the
    support set and to score all its queries; encode_ms_per_image: set by
    callers that encoded images (None when features came ready);
    queries_per_label: label -> queries it gave each episode, for the labels that
    took part (EpisodeSampler.queries_per_label: a label with too few items is
    absent, and the thesis protocol gives fewer than ``queries`` to a small label).
    """

    head: str
    ways: int
    shots: int
    queries: int
    episodes: int
    seed: int
    protocol: str
    accuracy: float
    ci95: float
    fit_ms: float
    predict_ms: float
    accuracies: tuple[float, ...] = field(repr=False, default=())
    encode_ms_per_image: float | None = None
    encoder: str | None = None
    queries_per_label: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form (per-episode accuracies left out)."""
        out = asdict(self)
        out.pop("accuracies")
        return out


def mean_ci95(values: np.ndarray) -> tuple[float, float]:
    """Mean and half-width of its 95% confidence interval (1.96 standard errors; 0 for one value)."""
    v = np.asarray(values, dtype=np.float64)
    if v.size < 2:
        return float(v.mean()) if v.size else 0.0, 0.0
    return float(v.mean()), float(1.96 * v.std(ddof=1) / math.sqrt(v.size))


def head_factory(head: HeadSpec, seed: int, head_params: Mapping[str, object] | None = None) -> Callable[[], Head]:
    """A zero-argument callable making fresh heads from a name (with params and seed) or a callable."""
    if callable(head):
        return head
    params = dict(head_params or {})
    params.setdefault("seed", seed)
    try:
        create_head(head, **params)  # fail early on a bad name or parameter
    except (TypeError, ValueError) as exc:
        raise FastvgError(
            f"Bad parameters for the {head} head ({exc}); see docs/fewshot.md for its parameters."
        ) from None
    return lambda: create_head(head, **params)


def evaluate(
    features_by_label: Mapping[str, np.ndarray],
    ways: int,
    shots: int,
    queries: int,
    episodes: int,
    seed: int = 0,
    head: HeadSpec = "prototype",
    head_params: Mapping[str, object] | None = None,
    protocol: str = "standard",
) -> EvaluationResult:
    """Accuracy of a head on random ways-way shots-shot episodes (see the module docstring)."""
    make = head_factory(head, seed, head_params)
    sampler = EpisodeSampler(features_by_label, ways, shots, queries, seed=seed, protocol=protocol)
    accs = np.empty(episodes)
    fit_s = predict_s = 0.0
    for e, ep in enumerate(progress(sampler.episodes(episodes), total=episodes, desc="episodes", unit="ep")):
        model = make()
        t0 = time.perf_counter()
        model.fit(ep.support, ep.support_labels)
        t1 = time.perf_counter()
        proba = model.predict_proba(ep.query)
        t2 = time.perf_counter()
        fit_s += t1 - t0
        predict_s += t2 - t1
        pred = np.asarray(model.classes_)[np.argmax(proba, axis=1)]
        accs[e] = float(np.mean(pred == np.asarray(ep.query_labels)))
    acc, ci = mean_ci95(accs)
    name = head if isinstance(head, str) else str(getattr(make(), "name", "custom"))
    n = max(episodes, 1)
    return EvaluationResult(
        name,
        ways,
        shots,
        queries,
        episodes,
        seed,
        protocol,
        acc,
        ci,
        1000 * fit_s / n,
        1000 * predict_s / n,
        tuple(float(a) for a in accs),
        queries_per_label=sampler.queries_per_label,
    )
