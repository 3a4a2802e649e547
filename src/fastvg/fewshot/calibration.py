"""The memory's own confidence model: what a head's scores mean *in this memory*, fitted on its examples.

    from fastvg.fewshot.calibration import fit_confidence
    model = fit_confidence(lambda: create_head("prototype"), support_x, support_labels)
    conf = model.confidence(head.predict_proba(frames))   # (n, K) chance each label is right
    model.tier(conf[0].max())                              # "sure", "likely", "unsure" or "unknown"

A head's scores depend on the encoder, the camera, the background and the kind
of objects, so no constant fitted to one data set can say when "This is a X."
is safe. Each time the agent's head changes, this module asks the memory
itself:

- **known objects** (leave-one-out): an example scored by a head fitted without
  it, its label still taught by its other examples; right when the head names
  its label;
- **never-seen objects** (leave-one-label-out): every example of a few labels
  scored by a head fitted without those labels; any name is wrong.

Both come from ``folds`` fits of a fresh head on part of the support (at most
``max_labels`` labels x ``max_per_label`` examples, so the cost stays bounded
for large memories). Three numbers per scored frame and label, all read from
``predict_proba`` (so every head can be calibrated): the closed-set margin
``log p_label - log p_best_other``, the open-set evidence
``logit(sum of the row)`` (a gated head's "not none of these"; constant for a
plain softmax) and the closed-set log-probability ``log(p_label / row sum)``.
A logistic regression of "named right" on them gives the *confidence*: the
chance, estimated on this memory, that a label is right. The head's own
constants (the prototype head's ``scale``, ``none_cosine``, ``none_slope``)
only scale these inputs linearly, so the fit absorbs them.

Tiers are conformal-style thresholds on that confidence (DialogueSettings):
``sure_at`` is the lowest confidence such that, among the calibration frames
at or above it, the error is at most 1 - sure_precision (0.95) at an upper
confidence bound, and no never-seen frame reaches it, out of at least
1 / (1 - sure_precision) - 1 = 19 never-seen *objects* (labels left out; a new
object beats m of them with a chance of at most 1 / (m + 1) however many
frames each has); ``likely_at`` the same for the band below it with
likely_precision (0.8), never-seen frames counted as effective_count says
(frames of one object that score alike count as one). Below ``guess_from``
(0.1) the agent says it does not know. Never-seen frames count at most half as
much as the known ones in the fit (they are the minority of what a camera
shows once objects are taught).

Too small to calibrate (fewer than three labels, or fewer than two right and
two wrong calibration frames): the *prior*, which never says "This is" or
"I think" and names its best guess as "I am not sure. Is this a/an X?", the
question whose "yes" stores the frame. With few calibration frames the
thresholds cannot be met either, so the top tiers open only as the memory
grows: "This is" once it has 20 labels, "I think" after about 5 right
calibration frames.

A fitted model can be kept with the memory and read back under the key it was
fitted for (calibration_key, saved_text, saved_model).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fastvg.config import DialogueSettings, tier_between
from fastvg.fewshot.base import Head

#: Bounds of the inputs (the margin of a label with no rival, logits of a saturated gate).
_CLIP = 20.0
_EPS = 1e-30
#: Calibration costs at most this many head fits on at most max_labels x max_per_label rows.
DEFAULT_FOLDS = 5
DEFAULT_MAX_LABELS = 100
DEFAULT_MAX_ROWS = 600
DEFAULT_MIN_PER_LABEL = 5
#: Ridge penalty of the logistic fit (per unit of sample weight), on standardised inputs.
_RIDGE = 1e-2
#: Never-seen frames weigh at most this fraction of the known frames' total weight.
NOVEL_WEIGHT = 0.5
#: Fewest right and wrong calibration frames for a fitted (not prior) model.
MIN_EACH = 2


def evidence(proba: np.ndarray) -> np.ndarray:
    """(n, K, 3) inputs of the confidence model for every label of every row of a head's predict_proba.

    [..., 0]: log p_label - log p_best_other (positive only for the best label);
    [..., 1]: logit of the row's sum (the head's belief that the frame is one of its labels);
    [..., 2]: log(p_label / row sum), the closed-set log-probability.
    """
    p = np.asarray(proba, dtype=np.float64)
    n, k = p.shape
    total = np.clip(p.sum(axis=1, keepdims=True), _EPS, 1.0)
    logp = np.log(np.maximum(p, _EPS))
    if k >= 2:
        two = np.partition(p, k - 2, axis=1)[:, k - 2 :]  # second best, best
        best, second = np.log(np.maximum(two[:, 1:], _EPS)), np.log(np.maximum(two[:, :1], _EPS))
        rival = np.where(logp >= best, second, best)  # the best label's rival is the second
        margin = logp - rival
    else:
        margin = np.full((n, k), _CLIP)
    gate = np.log(total) - np.log(np.maximum(1.0 - total, _EPS))
    out = np.empty((n, k, 3))
    out[..., 0] = np.clip(margin, -_CLIP, _CLIP)
    out[..., 1] = np.clip(np.broadcast_to(gate, (n, k)), -_CLIP, _CLIP)
    out[..., 2] = np.clip(logp - np.log(total), -2 * _CLIP, 0.0)
    return out


@dataclass(frozen=True)
class ConfidenceModel:
    """Confidence and tiers of one memory (see the module docstring).

    weights / bias: the logistic regression on :func:`evidence` (None: the
    prior, whose confidence is the head's score); sure_at / likely_at /
    unsure_at: lowest confidence of each tier (inf: the tier is closed);
    known / novel: calibration frames of known and never-seen objects.
    """

    weights: tuple[float, float, float] | None
    bias: float
    sure_at: float
    likely_at: float
    unsure_at: float
    known: int = 0
    novel: int = 0

    @property
    def calibrated(self) -> bool:
        """Whether the memory was large enough to fit the model (else the prior is used)."""
        return self.weights is not None

    def confidence(self, proba: np.ndarray) -> np.ndarray:
        """(n, K) chance that each label is right, from a head's predict_proba (n, K); monotone in each row.

        The model is fitted on the best label of each calibration frame; a label that is not its row's best
        (what "Where is the X?" reads on every region) is an extrapolation, and is held to its share of
        what the best label leaves: at most (1 - the best label's chance) x its head probability over the
        other labels' sum, so the chances of one row's labels add up to at most 1 (one object, one right
        label). Without that, a fit that leans on the open-set evidence alone gives every label of a
        region that shows some known object a chance near the best one's, and "finds" every label
        everywhere.
        """
        p = np.asarray(proba, dtype=np.float64)
        if p.ndim == 1:
            p = p[None, :]
        if self.weights is None or p.shape[1] == 0:
            return p.astype(np.float32)
        z = np.clip(evidence(p) @ np.asarray(self.weights) + self.bias, -60.0, 60.0)  # no overflow in exp
        conf = 1.0 / (1.0 + np.exp(-z))
        if conf.shape[1] > 1:
            rows = np.arange(conf.shape[0])
            best = p.argmax(axis=1)  # the head's best label: the one the model was fitted on
            top = conf[rows, best]
            rest = p.copy()
            rest[rows, best] = 0.0
            share = rest / np.maximum(rest.sum(axis=1, keepdims=True), _EPS)  # of what the best label leaves
            capped = np.minimum(conf, (1.0 - top)[:, None] * share)
            capped[rows, best] = top
            conf = capped
        return conf.astype(np.float32)

    def tier(self, confidence: float) -> str:
        """The dialogue tier of a label's confidence: "sure", "likely", "unsure" or "unknown"."""
        return tier_between(confidence, self.sure_at, self.likely_at, self.unsure_at)

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form (inf as None)."""

        def num(v: float) -> float | None:
            return None if math.isinf(v) else float(v)

        return {
            "calibrated": self.calibrated,
            "weights": list(self.weights) if self.weights else None,
            "bias": self.bias,
            "sure_at": num(self.sure_at),
            "likely_at": num(self.likely_at),
            "unsure_at": num(self.unsure_at),
            "known": self.known,
            "novel": self.novel,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ConfidenceModel:
        """The model as_dict described (None thresholds as inf); ValueError when it is not one."""

        def num(key: str) -> float:
            v = d.get(key)
            return math.inf if v is None else float(v)

        try:
            w = d.get("weights")
            weights = None if w is None else (float(w[0]), float(w[1]), float(w[2]))
            if w is not None and len(w) != 3:
                raise ValueError("three weights expected")
            return cls(
                weights,
                float(d.get("bias", 0.0)),
                num("sure_at"),
                num("likely_at"),
                num("unsure_at"),
                int(d.get("known", 0)),
                int(d.get("novel", 0)),
            )
        except (TypeError, IndexError, AttributeError) as exc:
            raise ValueError(f"not a confidence model: {exc}") from None


#: The prior: no "This is", no "I think"; every best guess is "I am not sure. Is this a/an X?".
PRIOR = ConfidenceModel(None, 0.0, math.inf, math.inf, 0.0)


@dataclass(frozen=True)
class CalibrationFrames:
    """What the memory's own examples look like to the head: evidence of each scored frame's best label,
    whether that label was right, and the frame's weight (never-seen frames weigh less, see NOVEL_WEIGHT)."""

    evidence: np.ndarray  # (m, 3)
    right: np.ndarray  # (m,) bool
    weight: np.ndarray  # (m,)
    never_seen: np.ndarray  # (m,) bool: scored without its label
    known: int
    novel: int
    group: np.ndarray | None = None  # (m,) int: the frame's own label (index into the sampled labels)


def held_out_frames(
    make_head: Callable[[], Head],
    features: np.ndarray,
    labels: Sequence[str],
    seed: int = 0,
    folds: int = DEFAULT_FOLDS,
    max_labels: int = DEFAULT_MAX_LABELS,
    max_per_label: int | None = None,
    max_rows: int = DEFAULT_MAX_ROWS,
    query_features: np.ndarray | None = None,
) -> CalibrationFrames | None:
    """Leave-one-out and leave-one-label-out frames of a support set (None: fewer than three labels).

    Each of ``folds`` fits leaves out every example of a 1/folds share of the
    (sampled) labels, which are then scored as never seen, and a share of the
    examples of every other label with at least two, scored as known; over the
    folds every such example is scored once each way. query_features: rows
    aligned with features (a view of each example, e.g. at a lower resolution)
    that the held-out examples are scored with instead; the heads are still
    fitted on features.
    """
    x = np.asarray(features, dtype=np.float32)
    q = x if query_features is None else np.asarray(query_features, dtype=np.float32)
    if q.shape != x.shape:
        raise ValueError(f"query_features {q.shape} must match features {x.shape}")
    y = np.asarray([str(v) for v in labels])
    classes, index = np.unique(y, return_inverse=True)
    if len(classes) < 3:
        return None
    rng = np.random.default_rng(seed)
    chosen = rng.permutation(len(classes))[:max_labels]
    # as many examples per label as the head has (its prototypes must look like the agent's), within max_rows
    if max_per_label is None:
        max_per_label = max(DEFAULT_MIN_PER_LABEL, max_rows // len(chosen))
    rows_of = []
    for c in chosen:
        rows = np.flatnonzero(index == c)
        if rows.shape[0] > max_per_label:
            rows = np.sort(rng.choice(rows, size=max_per_label, replace=False))
        rows_of.append(rng.permutation(rows))
    n_folds = max(2, min(folds, len(chosen)))
    groups = np.array_split(np.arange(len(chosen)), n_folds)
    fold_of_label = np.empty(len(chosen), dtype=np.int64)
    for f, group in enumerate(groups):
        fold_of_label[group] = f
    # each label's examples in n_folds - 1 chunks, one held out in each fold but its own: every example of a label
    # with two or more is scored once as known (by a head that has the label's other examples) and once as never seen
    held_in: list[dict[int, np.ndarray]] = []
    for j, rows in enumerate(rows_of):
        others = [f for f in range(n_folds) if f != fold_of_label[j]]
        chunks = np.array_split(rows, len(others)) if rows.shape[0] >= 2 else []
        held_in.append({f: c for f, c in zip(others, chunks) if c.shape[0]})
    ev, right, novel_flag, own_label = [], [], [], []
    label_of_row = np.empty(x.shape[0], dtype=np.int64)
    for j, rows in enumerate(rows_of):
        label_of_row[rows] = j
    for f, group in enumerate(groups):
        if len(chosen) - len(group) < 2:
            continue  # the fit needs two labels, as a memory's does
        out = set(group.tolist())
        train: list[int] = []
        known_q: list[int] = []
        novel_q: list[int] = []
        for j, rows in enumerate(rows_of):
            if j in out:
                novel_q.extend(rows.tolist())
            elif f in held_in[j]:
                held = set(held_in[j][f].tolist())
                known_q.extend(sorted(held))
                train.extend(int(r) for r in rows if int(r) not in held)
            else:
                train.extend(rows.tolist())
        queries = known_q + novel_q
        if not queries:
            continue
        train_idx = np.asarray(sorted(train))
        head = make_head().fit(x[train_idx], list(y[train_idx]))
        proba = np.asarray(head.predict_proba(q[np.asarray(queries)]), dtype=np.float64)
        best = proba.argmax(axis=1)
        e = evidence(proba)[np.arange(len(queries)), best]
        named = np.asarray(head.classes_).astype(str)[best]
        ev.append(e)
        right.append(
            np.concatenate(
                [named[: len(known_q)] == y[np.asarray(known_q, dtype=np.int64)], np.zeros(len(novel_q), dtype=bool)]
            )
        )
        novel_flag.append(np.concatenate([np.zeros(len(known_q), bool), np.ones(len(novel_q), bool)]))
        own_label.append(label_of_row[np.asarray(queries, dtype=np.int64)])
    if not ev:
        return None
    e_all, r_all, nov = np.concatenate(ev), np.concatenate(right), np.concatenate(novel_flag)
    n_known, n_novel = int((~nov).sum()), int(nov.sum())
    w_novel = min(1.0, NOVEL_WEIGHT * n_known / n_novel) if n_novel else 1.0
    weight = np.where(nov, w_novel, 1.0)
    return CalibrationFrames(e_all, r_all, weight, nov, n_known, n_novel, np.concatenate(own_label))


def effective_count(values: np.ndarray, groups: np.ndarray) -> float:
    """How many independent frames a set of frames is worth when frames of one label look alike (Kish).

    values: a score of each frame; groups: its label. Frames of one object are
    not independent draws: a new *object* is what the top tier must beat, so
    ten frames of one label count as one frame when they all score alike and as
    ten when their label tells nothing about their score. The design effect
    1 + (k - 1) ICC (k: frames per label, ICC: the share of the scores' variance
    between labels, one-way ANOVA estimate, in [0, 1]) divides the frame count.
    One frame per label, or one label: the number of labels.
    """
    v = np.asarray(values, dtype=np.float64)
    g = np.asarray(groups)
    n = v.shape[0]
    if n == 0:
        return 0.0
    _, idx, sizes = np.unique(g, return_inverse=True, return_counts=True)
    m = sizes.shape[0]
    if m < 2 or n == m:
        return float(m)
    means = np.bincount(idx, weights=v) / sizes
    msb = np.sum(sizes * (means - v.mean()) ** 2) / (m - 1)
    msw = np.sum((v - means[idx]) ** 2) / (n - m)
    k0 = (n - np.sum(sizes**2) / n) / (m - 1)  # mean label size, corrected for unequal sizes
    denom = msb + (k0 - 1) * msw
    icc = 1.0 if denom <= 0 else float(np.clip((msb - msw) / denom, 0.0, 1.0))
    return float(max(m, min(n, n / (1.0 + (k0 - 1) * icc))))


def fit_logistic(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted ridge logistic regression (Newton's method) on standardised inputs; slopes kept >= 0.

    Non-negative slopes keep the confidence monotone in each label's score, so
    the labels' order is the head's.
    """
    mu = np.average(x, axis=0, weights=w)
    sd = np.sqrt(np.average((x - mu) ** 2, axis=0, weights=w))
    sd = np.where(sd > 1e-9, sd, 1.0)
    xs = np.column_stack([(x - mu) / sd, np.ones(x.shape[0])])
    beta = np.zeros(xs.shape[1])
    ridge = _RIDGE * w.sum() * np.r_[np.ones(x.shape[1]), 0.0]
    active = np.ones(xs.shape[1], dtype=bool)
    for _ in range(50):
        p = 1.0 / (1.0 + np.exp(-np.clip(xs @ beta, -35, 35)))
        grad = xs.T @ (w * (p - y)) + ridge * beta
        hess = (xs * (w * p * (1 - p))[:, None]).T @ xs + np.diag(ridge + 1e-9)
        step = np.zeros_like(beta)
        step[active] = np.linalg.solve(hess[np.ix_(active, active)], grad[active])
        beta -= step
        negative = (beta[:-1] < 0) & active[:-1]
        if negative.any():  # a slope that wants to be negative is dropped (set to zero) and the rest refitted
            beta[:-1][negative] = 0.0
            active[:-1][negative] = False
            continue
        if np.max(np.abs(step)) < 1e-8:
            break
    slopes = beta[:-1] / sd
    return slopes, float(beta[-1] - np.sum(slopes * mu))


#: One-sided confidence of the bounds on a tier's error (z of the Wilson score bound: 90%).
BOUND_Z = 1.2816


def error_bound(errors: np.ndarray, frames: np.ndarray, z: float = BOUND_Z) -> np.ndarray:
    """Upper confidence bound on an error rate seen as errors / frames (Wilson score interval, one-sided).

    Zero errors in n frames bound it by z^2 / (n + z^2): 5% needs 32 frames at z = 1.28.
    """
    n = np.maximum(np.asarray(frames, dtype=np.float64), 1e-12)
    p = np.clip(np.asarray(errors, dtype=np.float64) / n, 0.0, 1.0)
    z2 = z * z
    return (p + z2 / (2 * n) + z * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n))) / (1 + z2 / n)


def conformal_threshold(
    confidence: np.ndarray,
    right: np.ndarray,
    weight: np.ndarray,
    precision: float,
    below: float = math.inf,
    never_seen: np.ndarray | None = None,
    beyond_every_never_seen: bool = False,
    never_seen_worth: float | None = None,
) -> float:
    """Lowest confidence t < below where the tier [t, below) keeps its promise on the calibration frames.

    Two bounds, each an upper confidence bound (error_bound) so that a few
    lucky frames do not open a tier: the error among the (weighted) frames in
    [t, below) is at most 1 - precision; and so is the share of the never-seen
    frames at or above t (a new object reaches the tier no more often than its
    error allows). beyond_every_never_seen (the top tier): instead, no
    never-seen frame at or above t, out of at least 1 / (1 - precision) - 1 of
    them (19 at 95%), so that a new object exchangeable with them beats them
    all with a chance of at most 1 - precision (the conformal rank argument).
    A new object that looks like a known one is the error a memory can least
    foresee (its look-alike is not among the labels yet), so the top tier asks
    this much. never_seen_worth: how many independent draws the never-seen
    frames are worth (default their number): the count in both bounds, so
    that twelve frames of one left-out object are not taken for twelve
    objects; fit_confidence passes the number of left-out objects for the top
    tier and effective_count for "I think". inf when no t meets both (the tier
    stays closed).
    """
    never = np.zeros(confidence.shape[0], dtype=bool) if never_seen is None else np.asarray(never_seen)
    n_never = int(never.sum())
    worth = float(n_never if never_seen_worth is None else min(n_never, never_seen_worth))
    sel = confidence < below
    c, r, w, nv = confidence[sel], right[sel], weight[sel], never[sel]
    order = np.argsort(-c, kind="stable")
    c, r, w, nv = c[order], r[order], w[order], nv[order]
    frames = np.cumsum(w)
    wrong = np.cumsum(w * ~r)
    ok = error_bound(wrong, frames) <= 1.0 - precision
    if n_never:
        above = (np.sum(never[~sel]) + np.cumsum(nv)) * (worth / n_never)
        if beyond_every_never_seen:
            ok &= (above == 0) & (1.0 / (worth + 1.0) <= 1.0 - precision)
        else:
            ok &= error_bound(above, np.full(above.shape, worth)) <= 1.0 - precision
    elif beyond_every_never_seen:
        return math.inf
    # only a cut between distinct confidences (ties go together)
    ok &= np.r_[c[1:] < c[:-1], True]
    if not ok.any():
        return math.inf
    return float(c[np.flatnonzero(ok)[-1]])


#: Changes whenever the fit or its rules change, so a model saved by another version is fitted again.
CALIBRATION_VERSION = 2


def calibration_key(ids: Sequence[int], labels: Sequence[str], context: Mapping[str, object]) -> str:
    """What a saved confidence model was fitted on: the support (example ids, which a memory never reuses,
    and their labels, in order) and the context (encoder, head and its parameters, seed, dialogue settings).
    Two fits with the same key give the same model (the fit is seeded), so a saved one can stand in."""
    h = hashlib.sha256()
    h.update(json.dumps({"version": CALIBRATION_VERSION, **context}, sort_keys=True, default=str).encode())
    h.update(np.asarray(ids, dtype=np.int64).tobytes())
    h.update("\n".join(labels).encode())
    h.update(str(len(labels)).encode())
    return h.hexdigest()


def saved_model(text: str | None, key: str) -> ConfidenceModel | None:
    """The model saved as ``text`` (see saved_text) when it was fitted under ``key``, else None (stale, absent
    or unreadable: fit it again)."""
    if not text:
        return None
    try:
        d = json.loads(text)
        if not isinstance(d, dict) or d.get("key") != key:
            return None
        return ConfidenceModel.from_dict(d["model"])
    except (ValueError, KeyError, TypeError):
        return None


def saved_text(model: ConfidenceModel, key: str) -> str:
    """The model and the key it was fitted under, as text to keep with the memory."""
    return json.dumps({"key": key, "model": model.as_dict()})


#: Memories up to this many rows are recalibrated after every change (the fit's folds cost about 0.15 ms per row:
#: under 30 ms here); larger ones when they have grown by RECALIBRATE_GROWTH since the last fit (and after every
#: full refit), so a typical learn stays within budget and one learn in every few pays the fit (at most
#: DEFAULT_MAX_ROWS rows are scored). 200 rows is 40 labels of 5 examples: the memories where one example moves
#: the calibration are recalibrated every time.
RECALIBRATE_UP_TO = 200
RECALIBRATE_GROWTH = 1.05


def recalibrate_after(rows_at_fit: int, rows_now: int) -> bool:
    """Whether a memory that grew from rows_at_fit to rows_now rows should refit its confidence model."""
    return rows_now <= RECALIBRATE_UP_TO or rows_now > RECALIBRATE_GROWTH * rows_at_fit


def fit_confidence(
    make_head: Callable[[], Head],
    features: np.ndarray,
    labels: Sequence[str],
    settings: DialogueSettings | None = None,
    seed: int = 0,
    folds: int = DEFAULT_FOLDS,
    max_labels: int = DEFAULT_MAX_LABELS,
    max_per_label: int | None = None,
    max_rows: int = DEFAULT_MAX_ROWS,
    query_features: np.ndarray | None = None,
) -> ConfidenceModel:
    """The confidence model of a support set: fitted on its held-out frames, or the prior when too small.

    query_features: see held_out_frames (a model of what views of the examples, not the examples, score).
    """
    settings = settings or DialogueSettings()
    frames = held_out_frames(
        make_head, features, labels, seed, folds, max_labels, max_per_label, max_rows, query_features
    )
    if frames is None or frames.right.sum() < MIN_EACH or (~frames.right).sum() < MIN_EACH:
        return PRIOR
    slopes, bias = fit_logistic(frames.evidence, frames.right.astype(np.float64), frames.weight)
    z = frames.evidence @ slopes + bias
    conf = 1.0 / (1.0 + np.exp(-z))
    nv = frames.never_seen
    # the top tier counts never-seen *objects* (a look-alike of a known label is one object, whatever its
    # frames); "I think" counts their frames, discounted by how much frames of one object score alike
    objects = float(len(np.unique(frames.group[nv]))) if frames.group is not None else None
    worth = effective_count(z[nv], frames.group[nv]) if frames.group is not None else None
    sure_at = conformal_threshold(
        conf,
        frames.right,
        frames.weight,
        settings.sure_precision,
        never_seen=frames.never_seen,
        beyond_every_never_seen=True,
        never_seen_worth=objects,
    )
    likely_at = conformal_threshold(
        conf,
        frames.right,
        frames.weight,
        settings.likely_precision,
        below=sure_at,
        never_seen=frames.never_seen,
        never_seen_worth=worth,
    )
    likely_at = min(likely_at, sure_at)
    unsure_at = min(settings.guess_from, likely_at)
    return ConfidenceModel(
        (float(slopes[0]), float(slopes[1]), float(slopes[2])),
        bias,
        sure_at,
        likely_at,
        unsure_at,
        frames.known,
        frames.novel,
    )
