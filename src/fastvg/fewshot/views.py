"""Which view of a frame a memory recognises with: the whole frame, its central object, or both, chosen per memory.

    from fastvg.fewshot.views import object_view, represent, choose_view
    crop = object_view(frame)                          # the central object's pixels (the frame when none is found)
    choice = choose_view(frame_x, object_x, labels)    # ViewChoice("object", ...) on a robot's table views
    head.fit(represent(choice.view, frame_x, object_x), labels)

A photo of one object that fills the picture (SOTA, a phone photo) is best
recognised whole: its surroundings are part of what was taught, and a crop
loses some of the object. A robot's view of a table (an object at a quarter
of the frame on a wood-grain table) is mostly table, and two different objects
on the same table look more alike, whole, than one object on two tables
(``benchmarks/focus_probe.py``: nearest-mean 20-way 5-shot accuracy on the
``table`` set 43 % whole, 57 % with the central object's crop beside it;
SOTA 2 points lower, shelf 3). No one rule is right for both, so each memory
decides from its own examples:

- **object view** (:func:`object_view`): the crop of the region proposal
  (:func:`fastvg.grounding.proposals.propose`, on the frame shrunk to
  :data:`SEARCH_SIDE`) nearest the frame's centre among the :data:`CANDIDATES`
  largest, with a :data:`MARGIN` of its size around it, cut from the frame
  itself; the frame when there is no usable proposal;
- **views** (:data:`VIEWS`): ``frame`` (the frame's features, as the head
  always had), ``object`` (the object view's), ``both`` (the normalised sum
  of the two, normalised);
- **the choice** (:func:`choose_view`): every example (of a bounded, stable
  sample, :func:`sample_rows`) is classified leave-one-out by the nearest
  class mean (SimpleShot: centred on the support mean, L2-normalised; exact,
  no refit) in each view. ``frame`` stays unless another view names
  significantly more of the memory's examples right: a one-sided exact sign
  test (McNemar) on the examples the two views disagree on, at
  :data:`ALPHA` split over the two alternatives (Bonferroni). The level is the
  usual 5 %, not a number fitted to any data set; ties and small memories keep
  the frame (cheaper: one encode per frame).

The view is a deterministic function of the memory's examples (their ids and
labels), so it is kept with the memory's confidence model under the same key
and a reopened memory keeps it without encoding anything. The head and the
confidence model are fitted on the chosen representation; a region of a frame
(grounding, a pointed box) is already object-centred and is its own object
view (:func:`represent_region`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from fastvg.fewshot.ops import l2_normalise
from fastvg.fewshot.regions import calibration_rows

View = Literal["frame", "object", "both"]
#: The views a memory can choose between; the first is the default.
VIEWS: tuple[View, ...] = ("frame", "object", "both")
#: Suffix of the object view's rows in the memory's feature table (``<encoder>@object``, by image hash).
VIEW_SUFFIX = "@object"
#: Among this many largest proposals, the one nearest the frame's centre is the object.
CANDIDATES = 3
#: Margin around the object's box, as a share of its width and height on each side.
MARGIN = 0.1
#: Longer side, in pixels, at which a bigger frame is looked at for its object (the crop is cut from the frame
#: itself): the encoders' input side, so the search costs a fraction of an encode (the proposals at 640 x 480
#: cost 1.4 to 1.9 encodes, docs/grounding.md).
SEARCH_SIDE = 224
#: Significance level of the choice (one-sided), over both alternatives to the frame.
ALPHA = 0.05
#: Most examples the choice reads (a stable sample: each label's earliest, see sample_rows).
MAX_ROWS = 600


def view_key(encoder_name: str) -> str:
    """The feature-table name of an encoder's object-view rows."""
    return f"{encoder_name}{VIEW_SUFFIX}"


def object_box(frame: np.ndarray) -> tuple[int, int, int, int] | None:
    """The central object's box (x0, y0, x1, y1) in pixels, margin included, or None when no proposal is usable."""
    from fastvg.grounding.proposals import propose
    from fastvg.vision.preprocess import MIN_SIDE

    h, w = frame.shape[:2]
    found = propose(frame, 8, work_side=SEARCH_SIDE)
    boxes = [b for b in found if b[2] - b[0] >= MIN_SIDE and b[3] - b[1] >= MIN_SIDE]
    if not boxes:
        return None
    largest = sorted(boxes, key=lambda b: -(b[2] - b[0]) * (b[3] - b[1]))[:CANDIDATES]
    x0, y0, x1, y1 = min(largest, key=lambda b: ((b[0] + b[2]) / 2 - w / 2) ** 2 + ((b[1] + b[3]) / 2 - h / 2) ** 2)
    mx, my = int(MARGIN * (x1 - x0)), int(MARGIN * (y1 - y0))
    return max(0, x0 - mx), max(0, y0 - my), min(w, x1 + mx), min(h, y1 + my)


def object_view(frame: np.ndarray) -> np.ndarray:
    """The pixels of the frame's central object (object_box), or the frame itself when there is none."""
    box = object_box(frame)
    if box is None:
        return frame
    x0, y0, x1, y1 = box
    return np.ascontiguousarray(frame[y0:y1, x0:x1])


def represent(view: str, frame_x: np.ndarray, object_x: np.ndarray | None) -> np.ndarray:
    """The rows a head sees in a view: frame features as they are, object features, or their normalised sum.

    object_x may be None for the frame view only.
    """
    if view == "frame":
        return np.asarray(frame_x, dtype=np.float32)
    if object_x is None:
        raise ValueError(f"the {view} view needs the object view's features")
    if view == "object":
        return np.asarray(object_x, dtype=np.float32)
    if view == "both":
        f = l2_normalise(np.asarray(frame_x, dtype=np.float32))
        o = l2_normalise(np.asarray(object_x, dtype=np.float32))
        return np.asarray(l2_normalise(f + o), dtype=np.float32)
    raise ValueError(f"unknown view {view!r}; one of {', '.join(VIEWS)}")


def represent_region(view: str, region_x: np.ndarray) -> np.ndarray:
    """The rows a head sees for crops of a frame (already object-centred): each is its own object view."""
    return represent(view, region_x, region_x)


def sample_rows(labels: Sequence[str], ids: Sequence[int], max_rows: int = MAX_ROWS) -> np.ndarray:
    """The rows the choice reads: each label's earliest examples within max_rows (fewshot.regions.calibration_rows)."""
    return calibration_rows(labels, ids, max_rows)


def per_label_sampled(n_labels: int, max_rows: int = MAX_ROWS) -> int:
    """How many of each label's earliest examples sample_rows may read (a stored example beyond needs no view)."""
    from fastvg.fewshot.regions import per_label_and_labels

    return per_label_and_labels(n_labels, max_rows)[0]


def loo_right(x: np.ndarray, labels: Sequence[str]) -> np.ndarray:
    """Whether each row is named right by the nearest class mean of the other rows (SimpleShot, exact leave-one-out).

    Features are centred on the mean of all rows and L2-normalised; a row's own
    label's mean leaves it out. Rows whose label has one example are False
    (there is nothing left to name them by); callers skip them.
    """
    z = l2_normalise(np.asarray(x, dtype=np.float32) - np.asarray(x, dtype=np.float32).mean(axis=0))
    classes, index = np.unique(np.asarray([str(v) for v in labels]), return_inverse=True)
    counts = np.bincount(index, minlength=len(classes))
    # class sums by one sorted reduceat (np.add.at is unbuffered: about half of a learn's time at 50 rows)
    order = np.argsort(index, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    sums = np.add.reduceat(z[order].astype(np.float64), starts, axis=0)
    dots = z.astype(np.float64) @ sums.T  # (n, K): z_i . S_k
    sq = np.einsum("kd,kd->k", sums, sums)
    cos = dots / np.sqrt(np.maximum(sq, 1e-24))[None, :]
    rows = np.arange(z.shape[0])
    own = dots[rows, index]
    own_norm = np.sqrt(np.maximum(sq[index] - 2.0 * own + np.einsum("ij,ij->i", z, z), 1e-24))
    cos[rows, index] = (own - np.einsum("ij,ij->i", z, z)) / own_norm
    return (cos.argmax(axis=1) == index) & (counts[index] >= 2)


def sign_test(wins: int, losses: int) -> float:
    """One-sided exact p-value of at least ``wins`` wins out of wins + losses discordant pairs at even odds."""
    n = wins + losses
    if n == 0:
        return 1.0
    return float(sum(math.comb(n, k) for k in range(wins, n + 1)) / 2.0**n)


@dataclass(frozen=True)
class ViewChoice:
    """A memory's view and what decided it: examples scored, and how many each view named right."""

    view: View = "frame"
    scored: int = 0
    right: tuple[tuple[str, int], ...] = ()
    p_value: float = 1.0  # of the chosen view against the frame (1.0: the frame)

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form (kept with the memory)."""
        return {"view": self.view, "scored": self.scored, "right": dict(self.right), "p_value": self.p_value}

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> ViewChoice:
        """The inverse of as_dict."""
        view = str(d["view"])
        if view not in VIEWS:
            raise ValueError(f"unknown view {view!r}")
        right = d.get("right") or {}
        assert isinstance(right, dict)
        p = d.get("p_value", 1.0)
        scored = d.get("scored", 0)
        return cls(
            view,
            int(scored) if isinstance(scored, (int, float)) else 0,
            tuple((str(k), int(v)) for k, v in right.items()),
            float(p) if isinstance(p, (int, float)) else 1.0,
        )


FRAME = ViewChoice()


def choose_view(frame_x: np.ndarray, object_x: np.ndarray, labels: Sequence[str], alpha: float = ALPHA) -> ViewChoice:
    """The view this memory recognises best in (module docstring): the frame unless another is significantly better.

    frame_x / object_x: (n, dim) features of the same examples, whole and their
    object view; labels: theirs. Fewer than three labels: the frame.
    """
    y = [str(v) for v in labels]
    if len(set(y)) < 3 or len(y) == 0:
        return FRAME
    counts: dict[str, int] = {}
    for v in y:
        counts[v] = counts.get(v, 0) + 1
    scored = np.asarray([counts[v] >= 2 for v in y])
    if scored.sum() == 0:
        return FRAME
    right = {v: loo_right(represent(v, frame_x, object_x), y)[scored] for v in VIEWS}
    totals = tuple((v, int(r.sum())) for v, r in right.items())
    base = right["frame"]
    level = alpha / (len(VIEWS) - 1)
    chosen: View = "frame"
    chosen_p = 1.0
    for v in VIEWS[1:]:
        p = sign_test(int((right[v] & ~base).sum()), int((~right[v] & base).sum()))
        if p < level and (chosen == "frame" or right[v].sum() > right[chosen].sum()):
            chosen, chosen_p = v, p
    return ViewChoice(chosen, int(scored.sum()), totals, chosen_p)
