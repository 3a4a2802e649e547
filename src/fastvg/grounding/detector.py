"""Detection by proposals and verification: the candidate regions' crops encoded and scored by the head.

    found = detect(frame, encoder, scorer, tier)
    region = region_at(frame, encoder, scorer, tier, point=(320, 200))

``scorer(features) -> (scores, classes)`` is the agent's: rows of
confidences in the order of ``classes`` (the agent's are the memory's
confidence model for regions, :mod:`fastvg.fewshot.regions`, applied to
its head's scores). ``tier(label, score)`` is the agent's own tier function
for regions, whose tiers the dialogue words answers with ("sure", "likely",
"unsure", "unknown"). No threshold is chosen here; what each question takes
from the tiers:

- ``detect`` (what the agent mentions unasked): the regions named at least
  "likely" by the label ranked first on them; when there is none, the one
  region whose best label has the highest score among those at least "unsure"
  (one best guess, as "What is this?" gives one). Eight regions each named
  whenever the memory gives it a 10 % chance would be eight guesses in one
  answer; "likely" is where the memory promises 80 %.
- ``locate(X)`` (the question names X): the regions where X's own score, read
  through ``presence`` (the agent's: moved by X's presence offset, how X
  scores other objects in this memory), is at least "unsure", whatever label
  ranks first there.
- pointing: of the regions under the point, the one ranked best by
  :func:`suppress`'s order.

Overlapping candidates are merged by non-maximum suppression (:func:`suppress`).

Why proposals and not the encoder's dense feature map: on the 2-core machine
the feature map of a 640 x 480 frame costs about eleven 224 x 224 encodes
(``python benchmarks/grounding.py --dense``, docs/grounding.md), the whole
budget of a ``detect`` before any box is verified; the proposals cost a few
milliseconds and leave the budget to encode up to :data:`MAX_CANDIDATES`
crops with the very encoder the memory's examples were encoded with.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from fastvg.grounding.proposals import covers_several, propose
from fastvg.grounding.types import Box, Detection, box_area, contains, intersection, iou
from fastvg.vision.encoders import Encoder

#: (features (n, dim)) -> (scores (n, n_labels), classes (n_labels,)).
Scorer = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
#: (label, score) -> "sure", "likely", "unsure" or "unknown".
Tier = Callable[[str, float], str]
#: (label, that label's confidences on regions) -> the confidences locate tests (the agent's: the region model's
#: presence offsets, fewshot/regions.py).
Presence = Callable[[str, np.ndarray], np.ndarray]
#: Order of the tiers, worst first.
TIER_RANK = {"unknown": 0, "unsure": 1, "likely": 2, "sure": 3}

#: Most candidate crops encoded per frame (the speed budget: see docs/grounding.md).
MAX_CANDIDATES = 8
#: Crops per encoder run (see score_boxes).
CROP_CHUNK = 1
#: Two detections overlapping by this IoU, or one covering this share of the other, are one object.
NMS_IOU = 0.4
NMS_COVER = 0.8
#: Side of the window looked at around a point that no proposal contains, as a share of the shorter side.
POINT_WINDOW = 0.4


@dataclass(frozen=True)
class Region:
    """The part of a frame an utterance is about: its box, its crop's features and the head's best label there."""

    box: Box
    features: np.ndarray
    label: str | None
    score: float


def crop(frame: np.ndarray, box: Box) -> np.ndarray:
    """The pixels of a box (a contiguous copy)."""
    x0, y0, x1, y1 = box
    return np.ascontiguousarray(frame[y0:y1, x0:x1])


def _usable(box: Box) -> bool:
    from fastvg.vision.preprocess import MIN_SIDE

    return box[2] - box[0] >= MIN_SIDE and box[3] - box[1] >= MIN_SIDE


def score_boxes(
    frame: np.ndarray, boxes: Sequence[Box], encoder: Encoder, scorer: Scorer
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features (n, dim), scores (n, n_labels) and the classes of the boxes' crops; the head scores them at once.

    The crops go through the encoder :data:`CROP_CHUNK` at a time: on the
    2-core machine eight single runs of ONNX Runtime were never slower than one
    batch of eight, and up to three times faster (``python benchmarks/grounding.py --chunks``,
    docs/grounding.md).
    """
    crops = [crop(frame, b) for b in boxes]
    feats = np.concatenate([encoder.encode(crops[i : i + CROP_CHUNK]) for i in range(0, len(crops), CROP_CHUNK)])
    scores, classes = scorer(feats)
    return feats, scores, classes


def _rank(d: Detection) -> tuple[int, int, float]:
    # among recognised regions the whole object beats a part; among unrecognised ones size means nothing
    rank = TIER_RANK.get(d.tier or "unknown", 0)
    return rank, box_area(d.box) if rank else 0, d.score


def _by_score(d: Detection) -> tuple[float, int]:
    return d.score, box_area(d.box)


def suppress(found: list[Detection], key: Callable[[Detection], tuple[float, ...]] = _rank) -> list[Detection]:
    """Non-maximum suppression: best first, without detections that overlap a better one.

    A box that holds two or more of the other detections' boxes, side by side,
    is a group the proposals joined, not an object: it goes first. Better means a larger key; the default: a higher
    tier, then the larger box (a whole object over a part of it that is
    recognised as well: the band of a jumper, the screen of a laptop), then
    the higher score.
    """
    boxes = [d.box for d in found]
    found = [d for d in found if not covers_several(d.box, boxes)]
    kept: list[Detection] = []
    for d in sorted(found, key=key, reverse=True):
        if all(
            iou(d.box, k.box) < NMS_IOU
            and intersection(d.box, k.box) < NMS_COVER * min(box_area(d.box), box_area(k.box))
            for k in kept
        ):
            kept.append(d)
    return kept


def union(a: Box, b: Box) -> Box:
    """The smallest box holding both."""
    return min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])


def merge_parts(found: list[Detection]) -> list[Detection]:
    """Detections of one label whose boxes overlap, as one: their boxes' union, with the better one's label, score and
    tier, in the order of the better one (found best first).

    The proposals can split one object into parts that are each recognised (the halves of a picture, a cup and its
    handle) and overlap too little for :func:`suppress` to drop either. Where, left of and right of read a box's
    centre, which a part moves: on composed scenes of cut-out objects, a part of a neighbour "right of" the X whose
    whole was left of it. Two places of one label that overlap are one object.
    """
    kept: list[Detection] = []
    for d in found:
        for i, k in enumerate(kept):
            if k.label == d.label and intersection(k.box, d.box) > 0:
                kept[i] = Detection(k.label, k.score, union(k.box, d.box), k.tier)
                break
        else:
            kept.append(d)
    return kept if len(kept) == len(found) else merge_parts(kept)  # a union may now overlap another


def _as_is(label: str, scores: np.ndarray) -> np.ndarray:
    return scores


def _found(label: str, score: float, box: Box, tier: Tier) -> Detection | None:
    t = tier(label, score)
    return Detection(label, score, box, t) if TIER_RANK.get(t, 0) > 0 else None


class Scan:
    """One look at a frame: its proposals' crops encoded and scored once; detect, locate and pointing read them.

    The whole frame's crop is scored only when a question needs it (no proposal recognised).
    """

    def __init__(
        self,
        frame: np.ndarray,
        encoder: Encoder,
        scorer: Scorer,
        tier: Tier,
        max_candidates: int = MAX_CANDIDATES,
        *,
        encoded: tuple[Sequence[Box], np.ndarray] | None = None,
        presence: Presence | None = None,
    ) -> None:
        """encoded: (boxes, their crops' features) already computed (measurements comparing rules on the same
        crops); then nothing is proposed or encoded here. presence: how locate reads a label's scores (None: as
        they are)."""
        self.frame, self.encoder, self.scorer, self.tier = frame, encoder, scorer, tier
        self.presence: Presence = presence if presence is not None else _as_is
        if encoded is not None:
            self.boxes = list(encoded[0])
            self.features = np.asarray(encoded[1], dtype=np.float32)
        else:
            self.boxes = [b for b in propose(frame, max_candidates) if _usable(b)]
        if encoded is not None and self.boxes:
            self.scores, self.classes = scorer(self.features)
        elif self.boxes:
            self.features, self.scores, self.classes = score_boxes(frame, self.boxes, encoder, scorer)
        else:
            self.features = np.zeros((0, getattr(encoder, "dim", 0)), dtype=np.float32)
            self.scores, self.classes = np.zeros((0, 0), dtype=np.float32), np.empty(0, dtype=object)
        self._whole: tuple[np.ndarray, np.ndarray] | None = None

    def _whole_scores(self) -> tuple[Box, np.ndarray, np.ndarray]:
        h, w = self.frame.shape[:2]
        if self._whole is None:
            _, scores, classes = score_boxes(self.frame, [(0, 0, w, h)], self.encoder, self.scorer)
            self._whole = (scores[0], classes)
        return (0, 0, w, h), self._whole[0], self._whole[1]

    def _named_proposals(self) -> list[Detection]:
        """The proposals whose best label is above "unknown"."""
        if not (self.boxes and self.scores.shape[1]):
            return []
        best = self.scores.argmax(axis=1)
        return [
            d
            for i, (b, j) in enumerate(zip(self.boxes, best))
            if (d := _found(str(self.classes[j]), float(self.scores[i, j]), b, self.tier)) is not None
        ]

    def detect(self) -> list[Detection]:
        """Every learned object found, best first (empty when no region's best label is above "unknown").

        Each candidate region is named by the label the head ranks first on its
        crop. The regions named at least "likely"; when there is none, the one
        best guess (the highest score among those at least "unsure"). The whole
        frame is a candidate only when no proposal is recognised (a frame that
        is one object, seen close up).
        """
        named = self._named_proposals()
        if not named:
            box, s, classes = self._whole_scores()
            if s.shape[0]:
                j = int(s.argmax())
                whole = _found(str(classes[j]), float(s[j]), box, self.tier)
                named = [whole] if whole is not None else []
        strong = [d for d in named if TIER_RANK.get(d.tier or "unknown", 0) >= TIER_RANK["likely"]]
        if strong:
            return merge_parts(suppress(strong))
        return suppress(named, key=_by_score)[:1]

    def locate(self, label: str) -> list[Detection]:
        """The places of one learned label, best first: regions whose presence score for it is above "unknown".

        Unlike detect, a region counts for the label whatever label the head
        ranks first there: the question names what to look for, and its answer
        is worded by the tier of that score, read through ``presence`` (the
        label judged against how it scores other objects). Ranked as :func:`suppress` ranks
        (tier, then the whole object over a part of it). The whole frame is looked at only when no proposal is
        recognised as anything (as in detect): a scene of other objects is not one big X.
        """
        where = np.flatnonzero(np.asarray(self.classes) == label)
        found: list[Detection] = []
        if where.size:
            column = self.presence(label, self.scores[:, int(where[0])])
            found = [
                d for i, b in enumerate(self.boxes) if (d := _found(label, float(column[i]), b, self.tier)) is not None
            ]
        if not found and not self._named_proposals():
            box, s, classes = self._whole_scores()
            where = np.flatnonzero(np.asarray(classes) == label)
            score = float(self.presence(label, s[int(where[0]) : int(where[0]) + 1])[0]) if where.size else 0.0
            whole = _found(label, score, box, self.tier) if where.size else None
            found = [whole] if whole is not None else []
        return merge_parts(suppress(found))

    def around(self, label: str) -> list[Detection]:
        """The label's best place first, then every other object detected: what a question about the label reads.

        The label is found as locate finds it, so "Where is the X?" and "What
        is left of the X?" are about the same X; the others are what detect
        mentions (regions named at least "unsure" include parts of objects named
        as something else, which a neighbour must not be), without those of the
        same object (overlapping the X, or of the X's label).
        """
        best = self.locate(label)[:1]
        if not best:
            return self.detect()
        anchor = best[0]
        others = [
            d
            for d in self.detect()
            if d.label != label and iou(d.box, anchor.box) < NMS_IOU and not contains(anchor.box, *d.centre)
        ]
        return best + others

    def region_at(self, x: float, y: float) -> Region:
        """The region a point refers to (:func:`region_at`), from this scan's crops: nothing encoded again."""
        inside = _under(self.boxes, x, y)
        if not inside:
            return _best_region(self.frame, _point_windows(self.frame, x, y), self.encoder, self.scorer, self.tier)
        picked = [self.boxes[i] for i in inside]
        return _pick(picked, self.features[inside], self.scores[inside], self.classes, self.tier)


def detect(
    frame: np.ndarray, encoder: Encoder, scorer: Scorer, tier: Tier, max_candidates: int = MAX_CANDIDATES
) -> list[Detection]:
    """Every learned object found in the frame, best first (:meth:`Scan.detect`)."""
    return Scan(frame, encoder, scorer, tier, max_candidates).detect()


def locate(
    frame: np.ndarray, label: str, encoder: Encoder, scorer: Scorer, tier: Tier, max_candidates: int = MAX_CANDIDATES
) -> list[Detection]:
    """The places of one learned label, best first (:meth:`Scan.locate`)."""
    return Scan(frame, encoder, scorer, tier, max_candidates).locate(label)


def _point_windows(frame: np.ndarray, x: float, y: float) -> list[Box]:
    h, w = frame.shape[:2]
    out = []
    for share in (POINT_WINDOW, POINT_WINDOW * 1.6):
        side = max(16, int(share * min(h, w)))
        x0 = int(min(max(0, x - side / 2), max(0, w - side)))
        y0 = int(min(max(0, y - side / 2), max(0, h - side)))
        out.append((x0, y0, min(w, x0 + side), min(h, y0 + side)))
    return out


def region_at(
    frame: np.ndarray,
    encoder: Encoder,
    scorer: Scorer,
    tier: Tier,
    point: tuple[float, float] | None = None,
    box: Box | None = None,
    max_candidates: int = MAX_CANDIDATES,
) -> Region:
    """The region a pointing gesture refers to, with its crop's features and best label.

    box: that box itself. point: of the proposals that contain the point (groups
    of objects left out), the one the head recognises best, ranked as
    :func:`suppress` ranks (tier, then the whole object over a part), so pointing
    at a mug's handle names the mug; else windows centred on the point.
    """
    if box is not None:
        feats, scores, classes = score_boxes(frame, [box], encoder, scorer)
        return _region(box, feats[0], scores[0], classes)
    if point is None:
        raise ValueError("region_at needs a point or a box")
    x, y = point
    proposed = [b for b in propose(frame, max_candidates) if _usable(b)]
    boxes = [proposed[i] for i in _under(proposed, x, y)] or _point_windows(frame, x, y)
    return _best_region(frame, boxes, encoder, scorer, tier)


def _under(boxes: Sequence[Box], x: float, y: float) -> list[int]:
    """Indices of the boxes that contain the point, groups of objects (covers_several) left out."""
    return [i for i, b in enumerate(boxes) if contains(b, x, y) and not covers_several(b, list(boxes))]


def _best_region(frame: np.ndarray, boxes: Sequence[Box], encoder: Encoder, scorer: Scorer, tier: Tier) -> Region:
    feats, scores, classes = score_boxes(frame, boxes, encoder, scorer)
    return _pick(boxes, feats, scores, classes, tier)


def _pick(boxes: Sequence[Box], feats: np.ndarray, scores: np.ndarray, classes: np.ndarray, tier: Tier) -> Region:
    """Of candidate boxes and their crops' scores, the region ranked best as :func:`suppress` ranks."""
    if not scores.shape[1]:
        return _region(boxes[0], feats[0], scores[0], classes)
    best = scores.argmax(axis=1)
    ranked = [
        Detection(str(classes[j]), float(scores[i, j]), b, tier(str(classes[j]), float(scores[i, j])))
        for i, (b, j) in enumerate(zip(boxes, best))
    ]
    i = max(range(len(boxes)), key=lambda k: _rank(ranked[k]))
    return _region(boxes[i], feats[i], scores[i], classes)


def _region(box: Box, features: np.ndarray, scores: np.ndarray, classes: np.ndarray) -> Region:
    if scores.shape[0] == 0:
        return Region(box, features, None, 0.0)
    j = int(scores.argmax())
    return Region(box, features, str(classes[j]), float(scores[j]))
