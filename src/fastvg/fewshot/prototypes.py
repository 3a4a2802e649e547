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
updates the touched prototypes (see its docstring). Recognition reads one
(n_labels, dim) matrix per frame: the gate compares the query with the raw
prototypes of the best-ranked ``gate_candidates`` labels only.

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
from typing import Any, Self

import numpy as np

from fastvg.fewshot.base import HeadBase, register_head
from fastvg.fewshot.ops import (
    check_fit_input,
    class_means,
    dot_rows,
    l2_normalise,
    open_set_gate,
    open_set_proba,
    row_norms,
    weighted_class_sums,
)

#: Calibrated defaults for EfficientNet-Lite0 features (docs/fewshot.md).
DEFAULT_SCALE = 20.0
DEFAULT_NONE_COSINE = 0.6
DEFAULT_NONE_SLOPE = 30.0
#: The open-set gate looks at the raw prototypes of this many best-ranked labels (see PrototypeHead.gate).
DEFAULT_GATE_CANDIDATES = 64


@register_head("prototype")
class PrototypeHead(HeadBase):
    """SimpleShot nearest class mean with a temperature and an open-set gate.

    scale: inverse temperature of the closed-set softmax; fit_scale: instead
    choose it on the support set by leave-one-out likelihood (needs two labels
    and a label with two examples; otherwise ``scale`` is kept);
    centre: subtract the support mean before normalising (SimpleShot's CL2N);
    none_cosine / none_slope: the open-set gate (None: no gate);
    gate_candidates: how many of the best-ranked labels the gate compares the
    query with (None: all; with no more labels than that it is exact);
    seed: accepted for the common interface (the head is deterministic).
    """

    supports_partial_fit = True
    supports_save = True

    def __init__(
        self,
        scale: float = DEFAULT_SCALE,
        fit_scale: bool = False,
        centre: bool = True,
        none_cosine: float | None = DEFAULT_NONE_COSINE,
        none_slope: float = DEFAULT_NONE_SLOPE,
        gate_candidates: int | None = DEFAULT_GATE_CANDIDATES,
        seed: int = 0,
    ) -> None:
        if gate_candidates is not None and gate_candidates < 1:
            raise ValueError(
                f"gate_candidates must be at least 1 (or None, null on the command line, for all labels), "
                f"got {gate_candidates}"
            )
        self.scale = scale
        self.fit_scale = fit_scale
        self.centre = centre
        self.none_cosine = none_cosine
        self.none_slope = none_slope
        self.gate_candidates = gate_candidates
        self.seed = seed

    # ------------------------------------------------------------------ fitting
    #: Support sets up to this size are always refitted exactly (a few ms); above it, partial_fit
    #: updates the touched prototypes only, with the centring mean of the last full fit.
    EXACT_UP_TO = 2000
    #: ... until the support has grown by this factor since that fit; then one full refit.
    REFIT_GROWTH = 1.25

    def fit(self, features: np.ndarray, labels: Sequence[str]) -> Self:
        """Keep the support set and compute one prototype per label."""
        x, classes, index = check_fit_input(features, labels)
        # spare rows, so the first partial_fit after a fit (the first learn after opening) copies nothing
        cap = x.shape[0] + max(64, x.shape[0] // 8)
        self._buffer = np.empty((cap, x.shape[1]), dtype=np.float32)
        self._buffer[: x.shape[0]] = x
        self._buffer_labels = np.empty(cap, dtype=object)
        self._buffer_labels[: x.shape[0]] = classes[index]
        self._n = x.shape[0]
        self._refresh()
        return self

    @property
    def support_(self) -> np.ndarray:
        """The support features (n, dim), in the order they were given."""
        return self._buffer[: self._n]

    @property
    def support_labels_(self) -> np.ndarray:
        """The label of each support row."""
        return self._buffer_labels[: self._n]

    def partial_fit(self, features: np.ndarray, labels: Sequence[str]) -> Self:
        """Add examples (of known or new labels): O(new rows x dim) on large support sets.

        Small support sets (<= EXACT_UP_TO rows) are refitted exactly. Larger ones
        keep the centring mean of their last full fit and update only the
        prototypes of the labels that got examples, until the support has grown
        by REFIT_GROWTH, when a full refit recentres it.
        """
        if not self.is_fitted():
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
            grown[: self._n] = self._buffer[: self._n]
            grown_labels = np.empty(cap, dtype=object)
            grown_labels[: self._n] = self._buffer_labels[: self._n]
            self._buffer, self._buffer_labels = grown, grown_labels
        self._buffer[self._n : need] = x
        self._buffer_labels[self._n : need] = labels
        self._n = need

    def _refresh(self) -> None:
        """Full fit: centring mean and both prototypes of every label, from the whole support set.

        Each prototype is the normalised sum of its examples' normalised
        (centred, or raw for the gate) features, computed as a weighted class
        sum of the raw rows: sum_i (x_i - m) / |x_i - m| = sum_i w_i x_i - m sum_i w_i.
        So the fit reads the support twice (norms, sums) and makes no centred
        or normalised copy of it (a 50,000 x 1280 fit: 1.6 s -> about 0.6 s).
        """
        x = self.support_
        classes, index = np.unique(self.support_labels_.astype(str), return_inverse=True)
        k = len(classes)
        self.mean_ = x.mean(axis=0) if self.centre else np.zeros(x.shape[1], np.float32)
        raw_norm, centred_norm = row_norms(x, self.mean_)
        # a row equal to the mean (one example in all) has no direction: it adds nothing, as l2_normalise's zero
        w_centred = np.where(
            centred_norm > 1e-6 * np.maximum(raw_norm, 1e-12), 1.0 / np.maximum(centred_norm, 1e-12), 0.0
        )
        w_raw = 1.0 / np.maximum(raw_norm, 1e-12)
        sums = weighted_class_sums(x, index, k, np.stack([w_centred, w_raw]))
        sums[0] -= np.bincount(index, weights=w_centred, minlength=k).astype(np.float32)[:, None] * self.mean_
        # rows with spare capacity, so a new label is not a copy of all of them; the sums themselves are
        # not kept: sum = prototype x norm, which is all _update needs
        cap = k + max(16, k // 2)
        self._protos = np.zeros((2, cap, x.shape[1]), dtype=np.float32)  # centred prototypes, raw ones
        self._sum_norms = np.zeros((2, cap), dtype=np.float32)
        for j in range(2):
            self._set_rows(j, np.arange(k), sums[j])
        self._row_of = {str(c): i for i, c in enumerate(classes)}
        self._labels_in_rows = list(classes.astype(str))
        self._set_classes()
        self._n_at_fit = self._n
        self.scale_ = float(self.scale)
        if self.fit_scale:
            self.scale_ = self._loo_scale(l2_normalise(x - self.mean_), index, k)

    def _set_rows(self, j: int, rows: np.ndarray, sums: np.ndarray) -> None:
        """Store the sums of prototype kind j (0 centred, 1 raw) for these rows as unit rows and norms."""
        norms = np.sqrt(np.einsum("ij,ij->i", sums, sums))
        self._sum_norms[j, rows] = norms
        self._protos[j, rows] = sums / np.maximum(norms, 1e-12)[:, None]

    def _update(self, x: np.ndarray, labels: np.ndarray) -> None:
        """Add rows to the per-label sums with the frozen centring mean; renormalise only touched prototypes."""
        new = [str(lbl) for lbl in dict.fromkeys(labels.astype(str)) if str(lbl) not in self._row_of]
        if new:
            k = len(self._labels_in_rows)
            if k + len(new) > self._protos.shape[1]:
                cap = 2 * (k + len(new))
                grown = np.zeros((2, cap, self._protos.shape[2]), dtype=np.float32)
                grown[:, :k] = self._protos[:, :k]
                grown_norms = np.zeros((2, cap), dtype=np.float32)
                grown_norms[:, :k] = self._sum_norms[:, :k]
                self._protos, self._sum_norms = grown, grown_norms
            for lbl in new:
                self._row_of[lbl] = len(self._labels_in_rows)
                self._labels_in_rows.append(lbl)
        rows = np.fromiter((self._row_of[str(lbl)] for lbl in labels), dtype=np.int64, count=len(labels))
        touched, where = np.unique(rows, return_inverse=True)
        for j, added in enumerate((l2_normalise(x - self.mean_), l2_normalise(x))):
            sums = self._protos[j, touched] * self._sum_norms[j, touched, None]
            np.add.at(sums, where, added)
            self._set_rows(j, touched, sums)
        if new:
            self._set_classes()

    @property
    def prototypes_(self) -> np.ndarray:
        """(n_labels, dim) normalised centred prototypes, in the order labels were first seen."""
        return self._protos[0, : len(self._labels_in_rows)]

    @property
    def raw_prototypes_(self) -> np.ndarray:
        """(n_labels, dim) normalised uncentred prototypes (the open-set gate's), same order."""
        return self._protos[1, : len(self._labels_in_rows)]

    @property
    def class_prototypes_(self) -> tuple[np.ndarray, np.ndarray]:
        """(centred, uncentred) normalised prototypes in the order of classes_ (the order of every score row)."""
        order = self._column_order
        return self.prototypes_[order], self.raw_prototypes_[order]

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
    def _queries(self, features: np.ndarray) -> np.ndarray:
        return np.asarray(features, dtype=np.float32).reshape(-1, self._buffer.shape[1])

    def gate(self, features: np.ndarray, closed_scores: np.ndarray) -> np.ndarray:
        """(n, 1) open-set gate of the queries; closed_scores: (n, n_classes), columns in classes_ order.

        The gate's cosine is the best uncentred cosine among the
        ``gate_candidates`` labels the closed-set scores rank highest (all
        labels when there are no more than that): a second product with every
        raw prototype would double the bytes read per frame, which is what
        recognition costs at 10,000 labels.
        """
        qn = l2_normalise(self._queries(features))
        raw = self.raw_prototypes_
        top = self.gate_candidates
        # a batch whose candidates would gather more rows than there are prototypes reads them once instead
        # (the gather of n x top rows cost 120 ms for 500 held-out queries at 100 labels; exact is 10 ms)
        if top is None or raw.shape[0] <= top or qn.shape[0] * top >= raw.shape[0]:
            return open_set_gate(dot_rows(qn, raw), self.none_cosine, self.none_slope)
        candidates = self._column_order[np.argpartition(-closed_scores, top - 1, axis=1)[:, :top]]  # -> rows
        return open_set_gate(np.einsum("nd,nkd->nk", qn, raw[candidates]), self.none_cosine, self.none_slope)

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """Confidence per label (n, n_classes): closed-set softmax times the open-set gate."""
        self.check_fitted()
        q = self._queries(features)
        cos = dot_rows(l2_normalise(q - self.mean_), self.prototypes_)[:, self._column_order]
        return open_set_proba(self.scale_ * cos, None) * self.gate(q, cos)

    # ------------------------------------------------------------------ saving
    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Parameters and (when fitted) the support set, for save_head."""
        params = self.get_params()
        arrays: dict[str, np.ndarray] = {}
        if self.is_fitted():
            arrays = {"support": self.support_, "support_labels": self.support_labels_.astype(str)}
        return params, arrays

    @classmethod
    def from_state(cls, params: dict[str, Any], arrays: dict[str, np.ndarray]) -> Self:
        """The head get_state described."""
        head = cls(**params)
        if "support" in arrays:
            head.fit(arrays["support"], list(arrays["support_labels"]))
        return head


@register_head("lda")
class ShrunkLDAHead(PrototypeHead):
    """Linear discriminant analysis with a shrunk shared covariance, on SimpleShot features.

    shrinkage: weight of the identity part of the covariance (0: the sample
    within-label covariance, 1: nearest mean); scale: multiplies the
    discriminant scores before the softmax; the open-set gate as PrototypeHead.
    """

    def __init__(
        self,
        shrinkage: float = 0.5,
        scale: float = 1.0,
        centre: bool = True,
        none_cosine: float | None = DEFAULT_NONE_COSINE,
        none_slope: float = DEFAULT_NONE_SLOPE,
        gate_candidates: int | None = DEFAULT_GATE_CANDIDATES,
        seed: int = 0,
    ) -> None:
        super().__init__(
            scale=scale,
            fit_scale=False,
            centre=centre,
            none_cosine=none_cosine,
            none_slope=none_slope,
            gate_candidates=gate_candidates,
            seed=seed,
        )
        if not 0.0 <= shrinkage <= 1.0:
            raise ValueError(f"shrinkage must be in [0, 1], got {shrinkage}")
        self.shrinkage = shrinkage

    def partial_fit(self, features: np.ndarray, labels: Sequence[str]) -> Self:
        """Add examples: a refit of the closed form (the shared covariance changes with every row)."""
        if not self.is_fitted():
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
        self.check_fitted()
        q = self._queries(features)
        scores = l2_normalise(q - self.mean_) @ self.lda_weights_.T + self.lda_bias_  # classes_ order
        return open_set_proba(self.scale * scores, None) * self.gate(q, scores)
