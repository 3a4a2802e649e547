"""Does the confidence mean what it says? Tier precision, ECE and open-set AUROC of a head (`fastvg calibration`).

    from fastvg.fewshot.reliability import calibrate
    rep = calibrate(features_by_label, ways=20, shots=5, queries=10, episodes=50, seed=0, head="prototype")
    rep.tiers["sure"].precision, rep.ece, rep.open_set[0].auroc, rep.as_dict()

This measures; fastvg.fewshot.calibration fits. In every episode the support
set is what a memory would hold: the confidence model is fitted on it
(fit_confidence, as the agent does after each change) and every query gets
the confidence and the tier the agent would give it (with
DialogueSettings(calibrated=False): fixed bounds on the head's top score,
config.tier_of). Closed set, on ways-way shots-shot episodes: per tier, the
share of queries and the precision (the top label is right); ECE: expected
calibration error of the top confidence (15 equal bins).

Open set: episodes that teach ``taught`` labels (shots each) and query both
taught labels and labels never taught; AUROC of the top confidence for telling
the two apart, and the share of never-taught queries that get "I am not sure"
or "I don't know" (not the two top tiers), for each number of taught labels.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from fastvg.config import TIERS, DialogueSettings, capped_tier, tier_of
from fastvg.fewshot.calibration import PRIOR, ConfidenceModel, fit_confidence
from fastvg.fewshot.episodes import EpisodeSampler
from fastvg.fewshot.evaluation import HeadSpec, head_factory
from fastvg.progress import progress


@dataclass(frozen=True)
class TierFigures:
    """Share of queries answered in a tier, and how often the top label was right there (None: empty tier)."""

    share: float
    precision: float | None
    count: int


#: The numbers of taught labels of the open-set figures unless told.
DEFAULT_TAUGHT = (1, 10)


@dataclass(frozen=True)
class OpenSetFigures:
    """Taught vs never-taught queries with ``taught`` labels learned.

    auroc: of the top score (1.0: every taught query scores above every other);
    never_taught_hedged: share of never-taught queries whose top score is below
    the two top tiers ("I am not sure" / "I don't know"); never_taught_unknown:
    "I don't know"; never_taught_sure: "This is"; taught_accuracy: top-1 accuracy on taught queries;
    taught_sure: share of taught queries answered in the sure tier.
    """

    taught: int
    auroc: float
    never_taught_hedged: float
    never_taught_unknown: float
    taught_accuracy: float
    taught_sure: float
    never_taught_sure: float = 0.0


@dataclass(frozen=True)
class CalibrationReport:
    """Figures of one head; see the module docstring.

    queries_per_label: the labels that took part (the others have too few items), with the queries each
    gave an episode (EpisodeSampler.queries_per_label); open_set: one entry for each taught count the
    labels that took part can give (``taught`` of them, and at least one never taught).
    """

    head: str
    ways: int
    shots: int
    episodes: int
    seed: int
    accuracy: float
    ece: float
    tiers: dict[str, TierFigures]
    open_set: list[OpenSetFigures] = field(default_factory=list)
    queries_per_label: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return asdict(self)


def expected_calibration_error(confidence: np.ndarray, correct: np.ndarray, bins: int = 15) -> float:
    """ECE: sum over equal-width confidence bins of |accuracy - mean confidence| weighted by the bin's share."""
    conf = np.asarray(confidence, dtype=np.float64)
    ok = np.asarray(correct, dtype=np.float64)
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(conf, edges[1:-1], right=True), 0, bins - 1)
    ece = 0.0
    for b in range(bins):
        sel = which == b
        if sel.any():
            ece += sel.mean() * abs(ok[sel].mean() - conf[sel].mean())
    return float(ece)


def auroc(positive: np.ndarray, negative: np.ndarray) -> float:
    """Area under the ROC curve: the chance that a random positive scores above a random negative (ties 1/2)."""
    pos = np.asarray(positive, dtype=np.float64)
    neg = np.asarray(negative, dtype=np.float64)
    if pos.size == 0 or neg.size == 0:
        return float("nan")
    scores = np.concatenate([pos, neg])
    order = scores.argsort(kind="mergesort")
    ranks = np.empty(scores.size)
    sorted_scores = scores[order]
    i = 0
    while i < scores.size:  # average ranks of ties
        j = i
        while j + 1 < scores.size and sorted_scores[j + 1] == sorted_scores[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    return float((ranks[: pos.size].sum() - pos.size * (pos.size + 1) / 2.0) / (pos.size * neg.size))


def tier_figures(tiers: np.ndarray, correct: np.ndarray) -> dict[str, TierFigures]:
    """Share and precision of each dialogue tier, from each query's tier and whether its top label was right."""
    tiers = np.asarray(tiers)
    out = {}
    for t in TIERS:
        sel = tiers == t
        out[t] = TierFigures(
            float(sel.mean()) if sel.size else 0.0, float(correct[sel].mean()) if sel.any() else None, int(sel.sum())
        )
    return out


def _scored(
    make, x: np.ndarray, y: list[str], queries: np.ndarray, settings: DialogueSettings, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit a head (and, when calibrated, its confidence model) on a support; top label, confidence, tier per query."""
    head = make().fit(x, y)
    proba = np.asarray(head.predict_proba(queries))
    model: ConfidenceModel = fit_confidence(make, x, y, settings, seed) if settings.calibrated else PRIOR
    conf = model.confidence(proba) if settings.calibrated else proba
    best = proba.argmax(axis=1)
    top = conf[np.arange(len(best)), best]
    tier = model.tier if settings.calibrated else (lambda c: tier_of(c, settings))
    counts = {lbl: y.count(lbl) for lbl in set(y)}
    classes = np.asarray(head.classes_).astype(str)
    tiers = np.array([capped_tier(tier(float(c)), counts[classes[b]], settings) for c, b in zip(top, best)])
    return classes[best], top, tiers


def _open_set(
    features_by_label: Mapping[str, np.ndarray],
    taught: int,
    shots: int,
    queries: int,
    episodes: int,
    seed: int,
    make,
    settings: DialogueSettings,
) -> OpenSetFigures:
    labels = sorted(features_by_label)
    rng = np.random.default_rng(seed)
    pos, neg, ok, pos_t, neg_t = [], [], [], [], []
    for _ in range(episodes):
        chosen = set(rng.choice(len(labels), size=taught, replace=False).tolist())
        s_x, s_y, q_x, q_y, n_x = [], [], [], [], []
        for c, lbl in enumerate(labels):
            items = features_by_label[lbl]
            order = rng.permutation(len(items))
            if c in chosen:
                s_x.append(items[order[:shots]])
                s_y += [lbl] * shots
                q_x.append(items[order[shots : shots + queries]])
                q_y += [lbl] * len(order[shots : shots + queries])
            else:
                n_x.append(items[order[:queries]])
        q_all = np.concatenate(q_x + n_x)
        named, top, tiers = _scored(make, np.concatenate(s_x), s_y, q_all, settings, seed)
        n_t = len(q_y)
        pos.append(top[:n_t])
        neg.append(top[n_t:])
        pos_t.append(tiers[:n_t])
        neg_t.append(tiers[n_t:])
        ok.append(named[:n_t] == np.asarray(q_y))
    pos_a, neg_a, ok_a = np.concatenate(pos), np.concatenate(neg), np.concatenate(ok)
    pt, nt = np.concatenate(pos_t), np.concatenate(neg_t)
    return OpenSetFigures(
        taught,
        auroc(pos_a, neg_a),
        float(np.mean(~np.isin(nt, ("sure", "likely")))),
        float(np.mean(nt == "unknown")),
        float(ok_a.mean()),
        float(np.mean(pt == "sure")),
        float(np.mean(nt == "sure")),
    )


def calibrate(
    features_by_label: Mapping[str, np.ndarray],
    ways: int = 20,
    shots: int = 5,
    queries: int = 10,
    episodes: int = 50,
    seed: int = 0,
    head: HeadSpec = "prototype",
    head_params: Mapping[str, object] | None = None,
    taught: Sequence[int] = DEFAULT_TAUGHT,
    settings: DialogueSettings | None = None,
    protocol: str = "standard",
) -> CalibrationReport:
    """Closed-set tier precision and ECE on ways-way episodes, and open-set figures for each ``taught`` count.

    settings: the dialogue tiers (default DialogueSettings(): the memory's confidence model).
    """
    settings = settings or DialogueSettings()
    make = head_factory(head, seed, head_params)
    sampler = EpisodeSampler(features_by_label, ways, shots, queries, seed=seed, protocol=protocol)
    tops, oks, tier_list = [], [], []
    for ep in progress(sampler.episodes(episodes), total=episodes, desc="calibration", unit="ep"):
        named, top_c, tiers = _scored(make, ep.support, list(ep.support_labels), ep.query, settings, seed)
        tops.append(top_c)
        tier_list.append(tiers)
        oks.append(named == np.asarray(ep.query_labels).astype(str))
    top, ok = np.concatenate(tops), np.concatenate(oks).astype(np.float64)
    # the labels the closed-set episodes use (enough items for shots + queries): a taught label with fewer
    # items than shots would give fewer support rows than labels
    usable = sampler.features
    open_set = [
        _open_set(usable, t, shots, queries, episodes, seed + 1, make, settings) for t in taught if 0 < t < len(usable)
    ]
    name = head if isinstance(head, str) else str(getattr(make(), "name", "custom"))
    return CalibrationReport(
        name,
        ways,
        shots,
        episodes,
        seed,
        float(ok.mean()),
        expected_calibration_error(top, ok),
        tier_figures(np.concatenate(tier_list), ok),
        open_set,
        sampler.queries_per_label,
    )
