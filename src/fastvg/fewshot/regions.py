"""What a region's scores mean in this memory: a confidence model for crops, fitted on the memory's own examples.

    from fastvg.fewshot.regions import RegionCalibration
    regions = RegionCalibration()
    model = regions.model(make_head, lambda: (support_x, labels, ids), encode_views, settings, key)
    conf = model.confidence(head.predict_proba(crop_features))   # as for whole frames
    model.tier(conf[0].max())

The memory's confidence model (``fewshot/calibration.py``) is fitted on its
examples as they were taught: whole frames. A region of a frame is the same
kind of object at fewer pixels (a cup 150 pixels wide in a 640 x 480 frame is
upsampled to the encoder's input), so its scores are lower and its head's
open-set gate shuts more often: the frame's tiers, or fixed bounds, misjudge
it. This module asks the memory what its known objects look like *small*:
each calibration example is shrunk so that its longer side is
:data:`REGION_SIDE` pixels (a region of a webcam frame) and encoded, and the
same leave-one-out / leave-one-label-out fit as for frames
(:func:`fastvg.fewshot.calibration.fit_confidence` with ``query_features``)
scores those views with heads fitted on the examples' full features. The
result is a :class:`~fastvg.fewshot.calibration.ConfidenceModel` like the
frame's, whose tiers keep the same promises (``sure_precision``,
``likely_precision``) on views of the memory's own examples.

**Presence offsets** (:func:`label_offsets`): "Where is the X?" asks about one
label on every region of a frame, so a label whose score rises on *other*
objects is "found" wherever they are. How much a label's score rises on
strangers is a property of the memory: the same views, scored by heads fitted
without them (folds, as above), give each label's mean logit-confidence on the
views of the other labels; a label's offset is how far that mean lies below
the labels' average (negative for a label that other objects score high),
weighted by how much it tells on those views (a logistic fit, 0 to 1).
``presence`` adds the offset to a label's logit-confidence before locate's
test, so each label is judged against how it scores strangers
(docs/grounding.md, *Presence compared*).

Cost: one encode per calibration example, at most :data:`MAX_VIEWS` of them
(a stable choice: the earliest examples of each label, so the views are reused
as the memory grows), encoded when the example is stored (the agent's learn and
imports ask :func:`views_next_example` / :class:`ViewTally`) or else the first
time grounding needs them; features are kept per example id. The fit itself is
the frame fit's (milliseconds).
"""

from __future__ import annotations

import bisect
import heapq
import threading
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from PIL import Image

from fastvg.config import DialogueSettings
from fastvg.fewshot.base import Head
from fastvg.fewshot.calibration import PRIOR, ConfidenceModel, fit_confidence, fit_logistic

#: Longer side, in pixels, of an example seen as a region: an object 18 % of a 640-pixel-wide frame.
REGION_SIDE = 112
#: Most examples viewed small for one fit (bounded cost: one encode each, the first time).
MAX_VIEWS = 120
#: Fewest examples per label in the calibration (leave-one-out needs two; more when few labels).
MIN_PER_LABEL = 3


def region_view(image: np.ndarray, side: int = REGION_SIDE) -> np.ndarray:
    """The image shrunk (bilinear, aspect kept) so that its longer side is side pixels; unchanged if smaller."""
    h, w = image.shape[:2]
    if max(h, w) <= side:
        return image
    f = side / max(h, w)
    small = Image.fromarray(np.ascontiguousarray(image)).resize(
        (max(1, round(w * f)), max(1, round(h * f))), Image.Resampling.BILINEAR
    )
    return np.asarray(small, dtype=np.uint8)


def calibration_rows(labels: Sequence[str], ids: Sequence[int], max_views: int = MAX_VIEWS) -> np.ndarray:
    """Rows of the support to view small: the earliest examples of each label, within max_views.

    Per label, its first max(MIN_PER_LABEL, max_views // labels) examples by id;
    with more labels than that allows, the labels whose CRC-32 of the name is
    smallest (a fixed choice, so the same examples are viewed as the memory grows).
    """
    by_label: dict[str, list[tuple[int, int]]] = {}
    for row, (lbl, i) in enumerate(zip(labels, ids)):
        by_label.setdefault(lbl, []).append((i, row))
    per, limit = per_label_and_labels(len(by_label), max_views)
    order = sorted(by_label, key=_label_key)[:limit]
    rows = [row for lbl in order for _, row in sorted(by_label[lbl])[:per]]
    return np.asarray(sorted(rows), dtype=np.int64)


def per_label_and_labels(n_labels: int, max_views: int = MAX_VIEWS) -> tuple[int, int]:
    """calibration_rows' bounds for a memory of n_labels: each label's earliest examples taken, and the most
    labels taken (those whose name's CRC-32 is smallest)."""
    per = max(MIN_PER_LABEL, max_views // max(1, n_labels))
    return per, max(1, max_views // per)


def _label_key(label: str) -> tuple[int, str]:
    return zlib.crc32(label.encode()), label


@dataclass(frozen=True)
class LabelOrder:
    """The first labels of a memory in calibration_rows' order (the smallest CRC-32 of the name first): as many
    as it can ever take when it must choose labels, max_views // MIN_PER_LABEL of them (every label then takes
    MIN_PER_LABEL examples), so views_next_example reads this instead of every label's name.

    Built once from the memory's labels (:meth:`of`, O(labels)) and kept beside the label counts as labels are
    added (:meth:`plus`, O(1)); a forget or a rename builds it again.
    """

    keys: tuple[tuple[int, str], ...] = ()
    size: int = MAX_VIEWS // MIN_PER_LABEL

    @classmethod
    def of(cls, labels: Iterable[str], max_views: int = MAX_VIEWS) -> LabelOrder:
        """The order of these (distinct) labels."""
        size = max_views // MIN_PER_LABEL
        return cls(tuple(heapq.nsmallest(size, map(_label_key, labels))), size)

    def plus(self, label: str) -> LabelOrder:
        """The order once label is one of the memory's labels too."""
        key = _label_key(label)
        at = bisect.bisect_left(self.keys, key)
        if at >= self.size or (at < len(self.keys) and self.keys[at] == key):
            return self
        return LabelOrder((*self.keys[:at], key, *self.keys[at:])[: self.size], self.size)

    def before(self, label: str) -> int:
        """How many of the memory's labels come before label (exact below size, else at least size)."""
        return bisect.bisect_left(self.keys, _label_key(label))


def views_next_example(
    label: str, counts: Mapping[str, int], max_views: int = MAX_VIEWS, order: LabelOrder | None = None
) -> bool:
    """Whether the next example of label, stored now, would be among calibration_rows' views.

    counts: the memory's examples per label before it (a label counted 0 is one about to be stored: it counts
    among the memory's labels). order: LabelOrder of counts' labels, when the caller keeps one (O(1)); without
    it, it is built here (O(labels), for a label's first examples in a memory of more than 40 labels). So the
    agent can view an example small when it stores it (one encode then, instead of many at the first look at
    a scene); calibration_rows stays what decides, and encodes whatever is missing.
    """
    n_labels = len(counts) + (label not in counts)
    per, limit = per_label_and_labels(n_labels, max_views)
    if counts.get(label, 0) >= per:
        return False
    if n_labels <= limit:
        return True
    if order is None:
        order = LabelOrder.of(counts, max_views)
    return order.before(label) < limit


class ViewTally:
    """views_next_example for examples stored one after another (an import, a bench memory): the counts and the
    label order kept as they are stored, O(1) an example.

    planned: the labels the run will store (an import's plan), counted among the memory's labels from the
    start, so the examples viewed are those calibration_rows reads once the run is stored, not the more that a
    count growing label by label would pick on the way (a small memory takes many views of each label).
    """

    def __init__(self, counts: Mapping[str, int], planned: Iterable[str] = (), max_views: int = MAX_VIEWS) -> None:
        self.counts = dict(counts)
        for label in planned:
            self.counts.setdefault(label, 0)
        self.max_views = max_views
        self.order = LabelOrder.of(self.counts, max_views)

    def next(self, label: str) -> bool:
        """Whether the example of label stored next is viewed; it is counted."""
        viewed = views_next_example(label, self.counts, self.max_views, self.order)
        if label not in self.counts:
            self.order = self.order.plus(label)
        self.counts[label] = self.counts.get(label, 0) + 1
        return viewed


#: Folds of the held-out scoring that gives the presence offsets.
OFFSET_FOLDS = 5


def _logit(confidence: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(confidence, dtype=np.float64), 1e-12, 1.0 - 1e-12)
    return np.log(c) - np.log1p(-c)


def label_offsets(
    make_head: Callable[[], Head],
    features: np.ndarray,
    labels: Sequence[str],
    views: np.ndarray,
    model: ConfidenceModel,
    folds: int = OFFSET_FOLDS,
) -> dict[str, float]:
    """Each label's presence offset (logit units), weighted by how much it told on the memory's own views.

    features / labels / views: the calibration rows (full features, labels,
    the same examples' region views). Each fold's views are scored by a head
    fitted on the other rows and turned into confidences by model (z: their
    logits). A label's raw offset is the labels' average minus its mean z on
    the views of every other label. Its weight k in [0, 1] is fitted on the
    same scores: a logistic regression of "the view is of this label" on z and
    the label's raw offset (computed without the view's own label, so a view
    does not vote on its own evidence); k is the offset's slope over z's.
    Empty with fewer than three labels or an uncalibrated model.
    """
    y = np.asarray([str(v) for v in labels])
    classes = sorted(set(y.tolist()))
    if len(classes) < 3 or not model.calibrated:
        return {}
    index = {c: i for i, c in enumerate(classes)}
    fold = np.zeros(y.shape[0], dtype=np.int64)
    for c in classes:  # each label's examples round-robin over the folds, so every head keeps most of them
        rows = np.flatnonzero(y == c)
        fold[rows] = np.arange(rows.shape[0]) % folds
    sums = np.zeros((len(classes), len(classes)))  # [label scored, label of the view]: sum of z
    counts = np.zeros_like(sums)
    scored, seen, zs = [], [], []
    x, q = np.asarray(features, dtype=np.float32), np.asarray(views, dtype=np.float32)
    for f in range(folds):
        out, kept = np.flatnonzero(fold == f), np.flatnonzero(fold != f)
        if not out.size or len(set(y[kept].tolist())) < 2:
            continue
        head = make_head().fit(x[kept], list(y[kept]))
        z = _logit(model.confidence(head.predict_proba(q[out])))
        cols = np.asarray([index[str(c)] for c in head.classes_])
        of_view = np.asarray([index[str(v)] for v in y[out]])
        a, b = np.meshgrid(cols, of_view)  # (views, labels): label scored, label of the view
        np.add.at(sums, (a, b), z)
        np.add.at(counts, (a, b), 1.0)
        scored.append(a.ravel())
        seen.append(b.ravel())
        zs.append(z.ravel())
    np.fill_diagonal(sums, 0.0)
    np.fill_diagonal(counts, 0.0)
    known = counts.sum(axis=1) > 0
    if known.sum() < 3:
        return {}
    mean = np.where(known, sums.sum(axis=1) / np.maximum(counts.sum(axis=1), 1.0), 0.0)
    average = float(mean[known].mean())
    raw = np.where(known, average - mean, 0.0)
    a_all, b_all, z_all = np.concatenate(scored), np.concatenate(seen), np.concatenate(zs)
    own = a_all == b_all
    rest = counts.sum(axis=1)[a_all] - counts[a_all, b_all]  # the scored label's strangers but the view's label
    without = np.where(
        own | (rest <= 0), mean[a_all], (sums.sum(axis=1)[a_all] - sums[a_all, b_all]) / np.maximum(rest, 1.0)
    )
    slopes, _ = fit_logistic(np.column_stack([z_all, average - without]), own.astype(np.float64), np.ones(own.shape[0]))
    k = float(np.clip(slopes[1] / slopes[0], 0.0, 1.0)) if slopes[0] > 0 else 0.0
    return {c: k * float(raw[i]) for c, i in index.items() if known[i] and k > 0.0}


def shifted(scores: np.ndarray, offset: float) -> np.ndarray:
    """Confidences moved by offset in logit units (0: unchanged)."""
    s = np.asarray(scores, dtype=np.float32)
    if offset == 0.0:
        return s
    return (1.0 / (1.0 + np.exp(-np.clip(_logit(s) + offset, -60.0, 60.0)))).astype(np.float32)


@dataclass(frozen=True)
class _Fitted:
    key: object
    model: ConfidenceModel
    offsets: dict[str, float]


class RegionCalibration:
    """The region confidence model of one agent, refitted when its key changes; views' features kept by example id."""

    def __init__(self) -> None:
        self._views: dict[int, np.ndarray] = {}
        self._fitted: _Fitted | None = None
        self._lock = threading.Lock()

    def model(
        self,
        make_head: Callable[[], Head],
        support: Callable[[], tuple[np.ndarray, Sequence[str], Sequence[int]]],
        encode_views: Callable[[Sequence[int]], np.ndarray],
        settings: DialogueSettings,
        key: object,
        seed: int = 0,
    ) -> ConfidenceModel:
        """The model for this support (fitted on first use and whenever key changes, e.g. the head's version).

        support() -> (features, labels, example ids) of the memory's examples, rows
        aligned (called only to fit, so it may copy); encode_views(example ids) ->
        their region views' features, rows in that order (the agent loads the
        stored images, :func:`region_view`, encodes them).
        """
        fitted = self._fitted
        if fitted is not None and fitted.key == key:
            return fitted.model
        with self._lock:
            fitted = self._fitted
            if fitted is not None and fitted.key == key:
                return fitted.model
            features, labels, ids = support()
            model, offsets = self._fit(make_head, features, labels, ids, encode_views, settings, seed)
            self._fitted = _Fitted(key, model, offsets)
            return model

    def presence(self, label: str, scores: np.ndarray) -> np.ndarray:
        """A label's region confidences as locate tests them: moved by the label's presence offset
        (:func:`label_offsets`) of the model last fitted; unchanged before any fit or for a label without one."""
        fitted = self._fitted
        return shifted(scores, fitted.offsets.get(label, 0.0) if fitted is not None else 0.0)

    def _fit(
        self,
        make_head: Callable[[], Head],
        features: np.ndarray,
        labels: Sequence[str],
        ids: Sequence[int],
        encode_views: Callable[[Sequence[int]], np.ndarray],
        settings: DialogueSettings,
        seed: int,
    ) -> tuple[ConfidenceModel, dict[str, float]]:
        if len(set(labels)) < 3:
            return PRIOR, {}
        rows = calibration_rows(labels, ids)
        chosen = [int(ids[r]) for r in rows]
        missing = [i for i in chosen if i not in self._views]
        if missing:
            for i, f in zip(missing, encode_views(missing)):
                self._views[i] = np.asarray(f, dtype=np.float32)
        live = {int(i) for i in ids}
        for i in [i for i in self._views if i not in live]:  # forgotten examples
            del self._views[i]
        views = np.stack([self._views[i] for i in chosen])
        x, y = np.asarray(features)[rows], [labels[r] for r in rows]
        model = fit_confidence(make_head, x, y, settings, seed=seed, query_features=views)
        return model, label_offsets(make_head, x, y, views, model)
