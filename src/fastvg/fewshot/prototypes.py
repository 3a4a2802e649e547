"""Nearest-class-mean heads: SimpleShot prototypes with an open-set gate.

``prototype`` (Wang et al. 2019, "SimpleShot"): every support feature is
centred (minus the support mean) and L2-normalised, each label's prototype is
the normalised mean of its examples, and a query's closed-set confidence is a
softmax over ``scale`` x cosine to each prototype.

Open set ("none of these"): centring on the support mean is meaningless with
one label (its prototype would be zero), and a softmax over one label is 1.0
for anything. So the closed-set softmax is multiplied by a gate,
``sigmoid(none_slope * (c - none_cosine))``, where c is the *uncentred*
cosine of the query with its nearest prototype: a frame unlike every learned
label gets a low score whatever the number of labels, and rows sum to at most
one. The defaults were calibrated on SOTA with EfficientNet-Lite0 features
(see docs/fewshot.md, `fastvg calibration`); ``none_cosine=None`` turns the
gate off (rows sum to one).

Adding examples or labels is cheap: ``partial_fit`` appends the features and
recomputes the means, O(n x dim).

``lda`` goes one step further on the same centred, normalised features: a
linear discriminant with one covariance shared by all labels, estimated from
the support's within-label scatter and shrunk towards a multiple of the
identity (``shrinkage``), inverted in the n-dimensional span of the support
(Woodbury), so a fit stays O(n^2 dim). With one example per label there is no
scatter and it is nearest-mean (Euclidean on the normalised features). Same
open-set gate and ``partial_fit`` (a refit of the closed form).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fastvg.fewshot.base import check_fit_input, open_set_proba, register_head

#: Calibrated defaults for EfficientNet-Lite0 features (docs/fewshot.md).
DEFAULT_SCALE = 20.0
DEFAULT_NONE_COSINE = 0.6
DEFAULT_NONE_SLOPE = 30.0


def l2_normalise(x: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (zero rows stay zero)."""
    x = np.asarray(x)
    if x.ndim == 2 and x.dtype == np.float32:
        # einsum: no (n, dim) temporary of squares, which matters at 50,000 x 1280
        norm = np.sqrt(np.einsum("ij,ij->i", x, x))[:, None]
    else:
        norm = np.linalg.norm(x, axis=-1, keepdims=True)
    return x / np.maximum(norm, 1e-12)


def class_means(x: np.ndarray, index: np.ndarray, n_classes: int) -> np.ndarray:
    """(n_classes, dim) mean of the rows of each class index.

    No (n_classes, n) one-hot matrix (2 GB and a 1.3 TFLOP product at 10,000
    labels x 5 examples) and no sorted copy of x: the rows are added rank by
    rank (every class's first example, then every class's second, ...), each
    rank one vectorised scatter in which no class repeats.
    """
    counts = np.bincount(index, minlength=n_classes)
    sums = np.zeros((n_classes, x.shape[1]), dtype=np.float32)
    if index.shape[0]:
        order = np.argsort(index, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(order.shape[0]) - np.repeat(np.cumsum(counts) - counts, counts)
        by_rank = np.argsort(rank, kind="stable")
        bounds = np.concatenate([[0], np.cumsum(np.bincount(rank))])
        for k in range(bounds.shape[0] - 1):
            rows = by_rank[bounds[k]:bounds[k + 1]]
            sums[index[rows]] += x[rows]
    return sums / np.maximum(counts, 1).astype(np.float32)[:, None]


def open_set_gate(raw_cosine: np.ndarray, none_cosine: float | None, none_slope: float) -> np.ndarray:
    """(n, 1) probability that a query is one of the learned labels, from its best uncentred cosine."""
    if none_cosine is None:
        return np.ones((raw_cosine.shape[0], 1), dtype=np.float32)
    best = raw_cosine.max(axis=1, keepdims=True)
    return (1.0 / (1.0 + np.exp(-none_slope * (best - none_cosine)))).astype(np.float32)


class PrototypeHead:
    """SimpleShot nearest class mean with a temperature and an open-set gate.

    scale: inverse temperature of the closed-set softmax; fit_scale: instead
    choose it on the support set by leave-one-out likelihood (needs two labels
    and a label with two examples; otherwise ``scale`` is kept);
    centre: subtract the support mean before normalising (SimpleShot's CL2N);
    none_cosine / none_slope: the open-set gate (None: no gate);
    seed: accepted for the common interface (the head is deterministic).
    """

    name = "prototype"

    def __init__(self, scale: float = DEFAULT_SCALE, fit_scale: bool = False, centre: bool = True,
                 none_cosine: float | None = DEFAULT_NONE_COSINE, none_slope: float = DEFAULT_NONE_SLOPE,
                 seed: int = 0) -> None:
        self.scale = scale
        self.fit_scale = fit_scale
        self.centre = centre
        self.none_cosine = none_cosine
        self.none_slope = none_slope
        self.seed = seed

    # ------------------------------------------------------------------ fitting
    #: Support sets up to this size are always refitted exactly (a few ms); above it, partial_fit
    #: updates the touched prototypes only, with the centring mean of the last full fit.
    EXACT_UP_TO = 2000
    #: ... until the support has grown by this factor since that fit; then one full refit.
    REFIT_GROWTH = 1.25

    def fit(self, features: np.ndarray, labels: Sequence[str]) -> PrototypeHead:
        """Keep the support set and compute one prototype per label."""
        x, classes, index = check_fit_input(features, labels)
        # spare rows, so the first partial_fit after a fit (the first learn after opening) copies nothing
        cap = x.shape[0] + max(64, x.shape[0] // 8)
        self._buffer = np.empty((cap, x.shape[1]), dtype=np.float32)
        self._buffer[:x.shape[0]] = x
        self._buffer_labels = np.empty(cap, dtype=object)
        self._buffer_labels[:x.shape[0]] = classes[index]
        self._n = x.shape[0]
        self._refresh()
        return self

    @property
    def support_(self) -> np.ndarray:
        """The support features (n, dim), in the order they were given."""
        return self._buffer[:self._n]

    @property
    def support_labels_(self) -> np.ndarray:
        """The label of each support row."""
        return self._buffer_labels[:self._n]

    def partial_fit(self, features: np.ndarray, labels: Sequence[str]) -> PrototypeHead:
        """Add examples (of known or new labels): O(new rows x dim) on large support sets.

        Small support sets (<= EXACT_UP_TO rows) are refitted exactly. Larger ones
        keep the centring mean of their last full fit and update only the
        prototypes of the labels that got examples, until the support has grown
        by REFIT_GROWTH, when a full refit recentres it.
        """
        if not hasattr(self, "_buffer"):
            return self.fit(features, labels)
        x, classes, index = check_fit_input(features, labels)
        if x.shape[1] != self._buffer.shape[1]:
            raise ValueError(f"features have {x.shape[1]} columns, the support set {self._buffer.shape[1]}")
        self._append(x, classes[index])
        if self._n <= self.EXACT_UP_TO or self._n > self.REFIT_GROWTH * self._n_at_fit:
            self._refresh()
        else:
            self._update(x, classes[index])
        return self

    def _append(self, x: np.ndarray, labels: np.ndarray) -> None:
        """Append rows to the support buffers, doubling their capacity when full (amortised O(new rows))."""
        need = self._n + x.shape[0]
        if need > self._buffer.shape[0]:
            cap = max(need, 2 * self._buffer.shape[0])
            grown = np.empty((cap, x.shape[1]), dtype=np.float32)
            grown[:self._n] = self._buffer[:self._n]
            grown_labels = np.empty(cap, dtype=object)
            grown_labels[:self._n] = self._buffer_labels[:self._n]
            self._buffer, self._buffer_labels = grown, grown_labels
        self._buffer[self._n:need] = x
        self._buffer_labels[self._n:need] = labels
        self._n = need

    def _refresh(self) -> None:
        """Full fit: centring mean, per-label sums and prototypes of the whole support set."""
        x = self.support_
        classes, index = np.unique(self.support_labels_.astype(str), return_inverse=True)
        self.mean_ = x.mean(axis=0) if self.centre else np.zeros(x.shape[1], np.float32)
        centred = l2_normalise(x - self.mean_)
        counts = np.bincount(index, minlength=len(classes)).astype(np.float32)[:, None]
        # per-label rows live in buffers with spare capacity, so a new label is not a copy of all of them
        k, cap = len(classes), len(classes) + max(16, len(classes) // 2)
        self._rows = np.zeros((4, cap, x.shape[1]), dtype=np.float32)  # sums, raw sums, prototypes, raw ones
        self._rows[0, :k] = class_means(centred, index, k) * counts
        self._rows[1, :k] = class_means(l2_normalise(x), index, k) * counts
        self._rows[2, :k] = l2_normalise(self._rows[0, :k])
        self._rows[3, :k] = l2_normalise(self._rows[1, :k])
        self._row_of = {str(c): i for i, c in enumerate(classes)}
        self._labels_in_rows = list(classes.astype(str))
        self._set_classes()
        self._n_at_fit = self._n
        self.scale_ = self._loo_scale(centred, index, len(classes)) if self.fit_scale else float(self.scale)

    def _update(self, x: np.ndarray, labels: np.ndarray) -> None:
        """Add rows to the per-label sums with the frozen centring mean; renormalise only touched prototypes."""
        new = [str(lbl) for lbl in dict.fromkeys(labels.astype(str)) if str(lbl) not in self._row_of]
        if new:
            k = len(self._labels_in_rows)
            if k + len(new) > self._rows.shape[1]:
                grown = np.zeros((4, 2 * (k + len(new)), self._rows.shape[2]), dtype=np.float32)
                grown[:, :k] = self._rows[:, :k]
                self._rows = grown
            for lbl in new:
                self._row_of[lbl] = len(self._labels_in_rows)
                self._labels_in_rows.append(lbl)
        rows = np.fromiter((self._row_of[str(lbl)] for lbl in labels), dtype=np.int64, count=len(labels))
        np.add.at(self._rows[0], rows, l2_normalise(x - self.mean_))
        np.add.at(self._rows[1], rows, l2_normalise(x))
        touched = np.unique(rows)
        self._rows[2, touched] = l2_normalise(self._rows[0, touched])
        self._rows[3, touched] = l2_normalise(self._rows[1, touched])
        if new:
            self._set_classes()

    @property
    def prototypes_(self) -> np.ndarray:
        """(n_labels, dim) normalised centred prototypes, in the order labels were first seen."""
        return self._rows[2, :len(self._labels_in_rows)]

    @property
    def raw_prototypes_(self) -> np.ndarray:
        """(n_labels, dim) normalised uncentred prototypes (the open-set gate's), same order."""
        return self._rows[3, :len(self._labels_in_rows)]

    def _set_classes(self) -> None:
        """classes_ sorted (the interface's column order) and the permutation from prototype rows to it."""
        in_rows = np.asarray(self._labels_in_rows)
        self._column_order = np.argsort(in_rows, kind="stable")
        self.classes_ = in_rows[self._column_order]

    def _loo_scale(self, centred: np.ndarray, index: np.ndarray, n_classes: int) -> float:
        counts = np.bincount(index, minlength=n_classes)
        usable = counts[index] >= 2
        if n_classes < 2 or not usable.any():
            return float(self.scale)
        sums = class_means(centred, index, n_classes) * counts[:, None]
        x = centred[usable]
        own = index[usable]
        protos = np.broadcast_to(sums, (x.shape[0], *sums.shape)).copy()
        protos[np.arange(x.shape[0]), own] -= x
        cos = np.einsum("nd,ncd->nc", x, l2_normalise(protos))
        best, best_nll = float(self.scale), np.inf
        for s in np.geomspace(1.0, 100.0, 41):
            z = s * cos
            z = z - z.max(axis=1, keepdims=True)
            nll = float(np.mean(np.log(np.exp(z).sum(axis=1)) - z[np.arange(x.shape[0]), own]))
            if nll < best_nll:
                best, best_nll = float(s), nll
        return best

    # --------------------------------------------------------------- predicting
    def cosines(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(centred cosines, uncentred cosines), each (n, n_classes) in classes_ order, of queries
        with the prototypes."""
        q = np.asarray(features, dtype=np.float32).reshape(-1, self._buffer.shape[1])
        order = self._column_order
        return ((l2_normalise(q - self.mean_) @ self.prototypes_.T)[:, order],
                (l2_normalise(q) @ self.raw_prototypes_.T)[:, order])

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """Confidence per label (n, n_classes): closed-set softmax times the open-set gate."""
        cos, raw = self.cosines(features)
        closed = open_set_proba(self.scale_ * cos, None)
        return closed * open_set_gate(raw, self.none_cosine, self.none_slope)

    # ------------------------------------------------------------------ saving
    def get_state(self) -> tuple[dict[str, object], dict[str, np.ndarray]]:
        """Parameters and (when fitted) the support set, for save_head."""
        params = {"scale": self.scale, "fit_scale": self.fit_scale, "centre": self.centre,
                  "none_cosine": self.none_cosine, "none_slope": self.none_slope, "seed": self.seed}
        arrays: dict[str, np.ndarray] = {}
        if hasattr(self, "support_"):
            arrays = {"support": self.support_, "support_labels": self.support_labels_.astype(str)}
        return params, arrays

    @classmethod
    def from_state(cls, params: dict[str, object], arrays: dict[str, np.ndarray]) -> PrototypeHead:
        """The head get_state described."""
        head = cls(**params)  # type: ignore[arg-type]
        if "support" in arrays:
            head.fit(arrays["support"], list(arrays["support_labels"]))
        return head


class ShrunkLDAHead(PrototypeHead):
    """Linear discriminant analysis with a shrunk shared covariance, on SimpleShot features.

    shrinkage: weight of the identity part of the covariance (0: the sample
    within-label covariance, 1: nearest mean); scale: multiplies the
    discriminant scores before the softmax; the open-set gate as PrototypeHead.
    """

    name = "lda"

    def __init__(self, shrinkage: float = 0.5, scale: float = 1.0, centre: bool = True,
                 none_cosine: float | None = DEFAULT_NONE_COSINE, none_slope: float = DEFAULT_NONE_SLOPE,
                 seed: int = 0) -> None:
        super().__init__(scale=scale, fit_scale=False, centre=centre, none_cosine=none_cosine,
                         none_slope=none_slope, seed=seed)
        if not 0.0 <= shrinkage <= 1.0:
            raise ValueError(f"shrinkage must be in [0, 1], got {shrinkage}")
        self.shrinkage = shrinkage

    def partial_fit(self, features: np.ndarray, labels: Sequence[str]) -> ShrunkLDAHead:
        """Add examples: a refit of the closed form (the shared covariance changes with every row)."""
        if not hasattr(self, "_buffer"):
            return self.fit(features, labels)
        x, classes, index = check_fit_input(features, labels)
        self._append(x, classes[index])
        self._refresh()
        return self

    def _refresh(self) -> None:
        super()._refresh()
        classes, index = np.unique(self.support_labels_.astype(str), return_inverse=True)
        x = l2_normalise(self.support_ - self.mean_)
        means = class_means(x, index, len(classes))
        resid = (x - means[index]).astype(np.float64)
        n, dim = resid.shape
        scatter = float(np.sum(resid * resid)) / n
        if scatter <= 1e-12 or self.shrinkage >= 1.0:
            weights = means.astype(np.float64)  # nearest mean: the covariance is a multiple of I
            var = max(scatter / dim, 1e-12) if scatter > 1e-12 else 1.0 / dim
            weights = weights / var
        else:
            a = self.shrinkage * scatter / dim
            k = (1.0 - self.shrinkage) / n
            gram = np.linalg.inv(a * np.eye(n) + k * resid @ resid.T)
            mu = means.astype(np.float64)
            weights = (mu - k * ((mu @ resid.T) @ gram) @ resid) / a
        self.lda_weights_ = weights.astype(np.float32)
        self.lda_bias_ = (-0.5 * np.sum(weights * means, axis=1)).astype(np.float32)

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """Confidence per label (n, n_classes): softmax of the discriminant scores times the open-set gate."""
        q = np.asarray(features, dtype=np.float32).reshape(-1, self.support_.shape[1])
        scores = l2_normalise(q - self.mean_) @ self.lda_weights_.T + self.lda_bias_
        closed = open_set_proba(self.scale * scores, None)
        return closed * open_set_gate(l2_normalise(q) @ self.raw_prototypes_.T, self.none_cosine, self.none_slope)

    def get_state(self) -> tuple[dict[str, object], dict[str, np.ndarray]]:
        """Parameters and (when fitted) the support set, for save_head."""
        params, arrays = super().get_state()
        params = {k: v for k, v in params.items() if k != "fit_scale"}
        params["shrinkage"] = self.shrinkage
        return params, arrays


register_head("prototype", PrototypeHead)
register_head("lda", ShrunkLDAHead)
