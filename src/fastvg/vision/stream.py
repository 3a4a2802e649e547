"""Evidence from the stream: the features of the last frames of one object, fused.

A camera shows one object for many frames while a person turns it: each frame
is another view of it, and the mean of the last few frames' features names it
better than one frame (docs/accuracy.md, "Evidence from the stream").

- :class:`SameObjectGate`: whether two frames show the same object, decided in
  feature space from what the user's own memory says: the cosine of two
  frames (about the memory's mean, as the head centres) against the cosines
  between the memory's examples of *different* labels; the threshold is the
  quantile of those that admits a different object at :data:`ADMIT_RATE`
  (a rate, not a constant fitted to a data set); each pair's cosine is taken
  about the mean of the other labels' examples, as a frame the memory never
  saw would be. A memory too small to say (fewer than 3 labels, or fewer than 2
  labels with 2 examples), or whose own same-label pairs clear the threshold
  no more often than different-label pairs, gets no gate: no fusion.
- :class:`FrameTrack`: one camera's last frames (at most :data:`TRACK_FRAMES`,
  none older than :data:`TRACK_SECONDS`); a new frame is fused with the
  newest earlier frames the gate says show the same object (the first that
  does not ends the track).

    gate = SameObjectGate.from_examples(memory_x, memory_labels)   # None: do not fuse
    track = FrameTrack()
    fused = track.add(features, gate, at=time.monotonic())          # fused.features, fused.frames

The mean is of the features as the encoder gave them (not normalised first):
a head centres features on its support's mean before it normalises, so the
fused vector must stay on the scale of a single frame's.

:class:`SteadyView`, the pixel test tried first (a frame-difference test on
32 x 32 grey thumbnails), stays for the benchmark that showed why it is not
enough: consecutive frames of a turned object are different views, which it
does not admit.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from PIL import Image

from fastvg.vision.preprocess import validate_frame

#: Side of the thumbnails the steadiness test compares.
THUMBNAIL = 32
#: Mean absolute grey difference (0..1) below which two frames show the same view: sensor noise and a
#: hand's tremor stay well under it, a new object or a turn of the camera is far above it.
DEFAULT_STEADY = 0.05


def thumbnail(frame: np.ndarray) -> np.ndarray:
    """32 x 32 grey thumbnail of an RGB frame, float32 in [0, 1]."""
    img = Image.fromarray(validate_frame(frame)).convert("L").resize((THUMBNAIL, THUMBNAIL), Image.Resampling.BILINEAR)
    return np.asarray(img, dtype=np.float32) / 255.0


def frame_difference(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute difference of two thumbnails (0: identical, 1: black against white)."""
    return float(np.mean(np.abs(a - b)))


class SteadyView:
    """The features of the last frames of a steady view, and their mean."""

    def __init__(self, max_frames: int = 3, steady: float = DEFAULT_STEADY) -> None:
        if max_frames < 1:
            raise ValueError(f"max_frames must be at least 1, got {max_frames}")
        self.max_frames = max_frames
        self.steady = steady
        self._thumbs: deque[np.ndarray] = deque(maxlen=max_frames)
        self._feats: deque[np.ndarray] = deque(maxlen=max_frames)

    def __len__(self) -> int:
        return len(self._feats)

    def add(self, frame: np.ndarray, features: np.ndarray) -> np.ndarray:
        """Add a frame and its features; the fused features of the steady view it belongs to."""
        thumb = thumbnail(frame)
        # keep the newest earlier frames that look like this one; the first that does not ends the view
        keep = 0
        for old in reversed(self._thumbs):
            if frame_difference(thumb, old) >= self.steady:
                break
            keep += 1
        while len(self._thumbs) > keep:
            self._thumbs.popleft()
            self._feats.popleft()
        f = np.asarray(features, dtype=np.float32)
        self._thumbs.append(thumb)
        self._feats.append(f)
        return np.mean(np.stack(self._feats), axis=0).astype(np.float32)

    def clear(self) -> None:
        """Forget the view (the object was taken away)."""
        self._thumbs.clear()
        self._feats.clear()


# ---------------------------------------------------------------- fusing the frames of one object

#: Most frames fused into one piece of evidence: the newest and up to two before it (docs/accuracy.md: a third
#: frame still adds, and more would reach back further than a turn of the object in the hand).
TRACK_FRAMES = 3
#: Seconds a frame stays evidence for the next. A property of a camera in front of a person, not of a data set:
#: a hand takes one object away and brings another in about a second or two, so a frame older than that may
#: show what was there before (the gate would still have to catch it), and a question asked after a pause
#: is about what is in front of the camera now. The page's live loop (5 to 10 frames a second) and a ROS node
#: at 2 Hz or more fill a track within it; a terminal chat without its preview asks too seldom to fuse.
TRACK_SECONDS = 2.0
#: The share of the memory's different-label example pairs whose cosine reaches the gate's threshold: how often
#: two different objects would be taken for one, so how often a swap of objects drags the old one into the new
#: one's answer. "Rarely": 1 in 100 (benchmarks/stream_fusion.py: at 1 % the first frame after a swap loses at
#: most 0.4 points on every set measured, at 5 % up to 2.7), a rate, not a cosine fitted to a data set.
ADMIT_RATE = 0.01
#: Most example rows the gate's quantile is read from. The pairs grow with the square of the rows (600 rows:
#: 180,000 pairs, 30 to 200 ms on the first live frame after the memory changed, a hitch at 30 frames a second);
#: the pairs of a fixed-seed sample of this many rows, a few of each label (gate_rows), each about the means of
#: every row, give the same quantile within about 0.15 points of admitted rate (tests/test_stream_fusion.py) at
#: a cost that stops growing with the square of the rows (13 to 16 ms at 600 rows against 66; docs/speed.md).
GATE_ROWS = 256
#: Seed of that sample: the same memory gets the same gate.
GATE_SEED = 0


def _unit(x: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.asarray(x / np.maximum(n, 1e-12), dtype=np.float32)


def gate_rows(labels: Sequence[str], max_rows: int = GATE_ROWS, seed: int = GATE_SEED) -> np.ndarray:
    """The rows the gate reads: every row when there are at most max_rows, else a fixed-seed sample of them.

    Per label, a random choice of max(2, max_rows // labels) of its rows, so same-label pairs remain; of the
    labels, when they are more than that allows, a random choice of as many as fit, those with two rows or more
    first (the same-label check needs them). Sorted row numbers.
    """
    if len(labels) <= max_rows:
        return np.arange(len(labels))
    _, y, counts = np.unique(np.asarray([str(v) for v in labels]), return_inverse=True, return_counts=True)
    return _sample_rows(y, counts, max_rows, seed)


def _sample_rows(y: np.ndarray, counts: np.ndarray, max_rows: int, seed: int) -> np.ndarray:
    """gate_rows of rows whose labels are coded y (0 .. labels - 1), counts rows each."""
    n, n_labels = y.shape[0], counts.shape[0]
    if n <= max_rows:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    per = max(2, max_rows // n_labels)
    order = np.lexsort((rng.random((n_labels,)), counts < 2))  # labels with two rows or more first, each in turn
    chosen = np.zeros(n_labels, dtype=bool)
    chosen[order[: max(1, max_rows // per)]] = True
    shuffled = rng.permutation(n)
    by_label = shuffled[np.argsort(y[shuffled], kind="stable")]  # rows grouped by label, random within each
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.arange(n) - np.repeat(starts, counts)  # each row's place in its label's random order
    keep = chosen[y[by_label]] & (rank < per)
    return np.sort(by_label[keep])


def pair_cosines(
    features: np.ndarray, labels: Sequence[str], rows: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The cosine of every pair of rows (i < j) about the mean of the rows of the other labels, and whether the
    pair has one label: (cosines, same), both (n (n - 1) / 2,). Pairs whose labels leave no other row are left out.

    rows: the rows whose pairs are taken (gate_rows' sample; default every row), in that order; the means are of
    every row either way, so a sample's cosines are the memory's own, not ones about a noisier mean.
    From the Gram matrix and per-label sums (no (pairs, dim) array): with T = the sum of the rows of neither
    label and m their number, c = T / m and cos = (x_i.x_j - c.(x_i + x_j) + c.c) / (|x_i - c| |x_j - c|).
    """
    _, y_all = np.unique(np.asarray([str(v) for v in labels]), return_inverse=True)
    return _coded_pair_cosines(np.asarray(features), y_all, rows)


def _coded_pair_cosines(x: np.ndarray, y_all: np.ndarray, rows: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """pair_cosines of rows whose labels are coded y_all (0 .. labels - 1)."""
    taken = np.arange(x.shape[0]) if rows is None else np.asarray(rows, dtype=np.int64)
    wanted, y = np.unique(y_all[taken], return_inverse=True)  # the labels of the rows taken, coded 0 .. w - 1
    members = np.flatnonzero(np.isin(y_all, wanted))
    members = members[np.argsort(y_all[members], kind="stable")]  # their rows, by label
    counts = np.bincount(y_all[members], minlength=wanted.max() + 1)[wanted].astype(np.float64)
    starts = np.concatenate([[0], np.cumsum(counts[:-1])]).astype(np.int64)
    # per-label sums by runs of sorted rows (np.add.at is unbuffered, slow), in float64 as every product below
    sums = np.add.reduceat(x[members], starts, axis=0, dtype=np.float64)
    total, n = x.sum(axis=0).astype(np.float64), float(x.shape[0])  # numpy's pairwise sum: float32 holds it
    xs = x[taken].astype(np.float64)
    gram, q, qs = xs @ xs.T, xs @ sums.T, xs @ total  # x_i.x_j, x_i.S_l, x_i.S
    h, hs, ss = sums @ sums.T, sums @ total, float(total @ total)  # S_a.S_b, S_a.S, S.S
    i, j = np.triu_indices(xs.shape[0], k=1)
    a, b = y[i], y[j]
    same = a == b
    other = np.where(same, 0.0, 1.0)  # label b counts as a second label to leave out only when it is another
    m = n - counts[a] - other * counts[b]
    keep = m > 0
    i, j, a, b, same, other, m = i[keep], j[keep], a[keep], b[keep], same[keep], other[keep], m[keep]
    ic = (qs[i] - q[i, a] - other * q[i, b]) / m  # x_i.c
    jc = (qs[j] - q[j, a] - other * q[j, b]) / m
    cc = (ss + h[a, a] - 2 * hs[a] + other * (h[b, b] - 2 * hs[b] + 2 * h[a, b])) / m**2  # |T|^2 / m^2
    ni = np.maximum(gram[i, i] - 2 * ic + cc, 1e-24)
    nj = np.maximum(gram[j, j] - 2 * jc + cc, 1e-24)
    cos = (gram[i, j] - ic - jc + cc) / np.sqrt(ni * nj)
    return cos.astype(np.float32), same


@dataclass(frozen=True)
class SameObjectGate:
    """Whether two frames show the same object, from what one memory's examples look like.

    centre: the memory's mean feature (cosines are taken about it, as the head
    centres on its support); threshold: the cosine from which two frames count
    as the same object; same_rate: the share of the memory's same-label pairs
    that reach it (what the gate admits of one object seen two ways, for reports).
    """

    centre: np.ndarray
    threshold: float
    same_rate: float = 1.0

    @classmethod
    def from_examples(
        cls, features: np.ndarray, labels: Sequence[str], rate: float = ADMIT_RATE, check_same: bool = True
    ) -> SameObjectGate | None:
        """The gate of a memory's examples (rows of raw features and their labels), or None when they cannot say.

        threshold: the (1 - rate) quantile of the cosines between examples of
        different labels, so a different object is admitted at about that rate;
        read from at most GATE_ROWS of the rows (gate_rows: the pairs grow with
        the square of the rows), the centre from every row.
        Each pair's cosine is taken about the mean of the *other* labels'
        examples (pair_cosines): about a mean that holds the two labels, their
        examples lie on opposite sides of it by construction (with 2 labels
        every such cosine is negative), which a frame of a new place or a new
        object is not. None (no fusion) with fewer than 3 labels (no other
        label to centre on), with fewer than 2 labels of at least 2 examples
        (no picture of what one object seen twice looks like), or when the
        memory's same-label pairs reach the threshold no more often than its
        different-label pairs do (the cosine cannot tell its objects apart).
        check_same=False drops both same-label conditions: for measurements of
        one-shot memories only, the agent always checks.
        """
        if not 0.0 < rate < 1.0:
            raise ValueError(f"rate must be in (0, 1), got {rate}")
        x = np.asarray(features, dtype=np.float32)
        names = np.asarray([str(v) for v in labels])
        if x.ndim != 2 or x.shape[0] != names.shape[0]:
            raise ValueError(f"features {x.shape} and {names.shape[0]} labels do not match")
        _, y, counts = np.unique(names, return_inverse=True, return_counts=True)
        if counts.size < 3 or (check_same and int(np.sum(counts >= 2)) < 2):
            return None
        rows = _sample_rows(y, counts, GATE_ROWS, GATE_SEED)  # gate_rows and pair_cosines, the labels already coded
        cos, same = _coded_pair_cosines(x, y, rows)
        threshold = float(np.quantile(cos[~same], 1.0 - rate))
        same_rate = float(np.mean(cos[same] >= threshold)) if same.any() else float("nan")
        if check_same and same_rate <= rate:
            return None
        return cls(x.mean(axis=0).astype(np.float32), threshold, same_rate)

    def cosines(self, features: np.ndarray, others: np.ndarray) -> np.ndarray:
        """Cosine (about the centre) of one frame's features with each row of others."""
        a = _unit(np.asarray(features, dtype=np.float32) - self.centre)
        b = _unit(np.asarray(others, dtype=np.float32).reshape(-1, self.centre.shape[0]) - self.centre)
        return np.asarray(b @ a, dtype=np.float32)

    def same(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether two frames' features show the same object."""
        return bool(self.cosines(a, b)[0] >= self.threshold)


@dataclass(frozen=True)
class Fused:
    """The evidence of a frame: its features fused with those of the earlier frames of the same object.

    features / objects: the mean raw features (and object-view features, when
    the frame had them) of the frames fused; frames: how many (1: the frame alone).
    """

    features: np.ndarray
    objects: np.ndarray | None
    frames: int


@dataclass
class _Entry:
    features: np.ndarray
    objects: np.ndarray | None
    at: float
    key: str | None


class FrameTrack:
    """One camera's last frames of one object, and their fused features (not thread-safe: the owner locks)."""

    def __init__(self, max_frames: int = TRACK_FRAMES, seconds: float = TRACK_SECONDS) -> None:
        if max_frames < 1:
            raise ValueError(f"max_frames must be at least 1, got {max_frames}")
        if seconds <= 0:
            raise ValueError(f"seconds must be positive, got {seconds}")
        self.max_frames = max_frames
        self.seconds = seconds
        self._entries: deque[_Entry] = deque(maxlen=max_frames)

    def __len__(self) -> int:
        return len(self._entries)

    def add(
        self,
        features: np.ndarray,
        gate: SameObjectGate | None,
        at: float,
        key: str | None = None,
        objects: np.ndarray | None = None,
    ) -> Fused:
        """Add a frame seen at time ``at`` (seconds, monotonic); the fused evidence of it and its object's frames.

        Earlier frames count while they are younger than ``seconds`` and, newest
        first, the gate says they show the same object; the first that does
        not (and all before it) leaves the track. No gate: the frame alone.
        key: the frame's identity (its image hash): the same frame seen again
        (a still image, a node polling faster than its camera) is one frame,
        not a heavier vote. objects: the frame's object-view features, when the
        memory recognises in that view; earlier frames without them are not fused.
        """
        f = np.asarray(features, dtype=np.float32)
        o = None if objects is None else np.asarray(objects, dtype=np.float32)
        kept: list[_Entry] = []
        if gate is not None:
            young = [e for e in self._entries if 0.0 <= at - e.at <= self.seconds]
            if young and key is not None and young[-1].key == key:
                young.pop()  # the same frame again: it replaces itself
            if young:
                near = gate.cosines(f, np.stack([e.features for e in young]))
                for e, c in zip(reversed(young), near[::-1]):
                    if c < gate.threshold or (o is not None and e.objects is None):
                        break
                    kept.append(e)
                kept.reverse()
        self._entries.clear()
        self._entries.extend(kept[-(self.max_frames - 1) :] if self.max_frames > 1 else [])
        self._entries.append(_Entry(f, o, at, key))
        fused = np.mean(np.stack([e.features for e in self._entries]), axis=0).astype(np.float32)
        fused_objects = None
        if o is not None:
            fused_objects = np.mean(np.stack([e.objects for e in self._entries if e.objects is not None]), axis=0)
            fused_objects = fused_objects.astype(np.float32)
        return Fused(fused, fused_objects, len(self._entries))

    def clear(self) -> None:
        """Forget the track (the camera was turned away, the object taken)."""
        self._entries.clear()
