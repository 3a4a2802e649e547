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

Cost: one encode per calibration example, at most :data:`MAX_VIEWS` of them
(a stable choice: the earliest examples of each label, so the views are reused
as the memory grows), encoded the first time grounding needs them, never when
learning; features are kept per example id. The fit itself is the frame fit's
(milliseconds).
"""

from __future__ import annotations

import threading
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from PIL import Image

from fastvg.config import DialogueSettings
from fastvg.fewshot.base import Head
from fastvg.fewshot.calibration import PRIOR, ConfidenceModel, fit_confidence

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
    per = max(MIN_PER_LABEL, max_views // max(1, len(by_label)))
    order = sorted(by_label, key=lambda lbl: (zlib.crc32(lbl.encode()), lbl))[: max(1, max_views // per)]
    rows = [row for lbl in order for _, row in sorted(by_label[lbl])[:per]]
    return np.asarray(sorted(rows), dtype=np.int64)


@dataclass(frozen=True)
class _Fitted:
    key: object
    model: ConfidenceModel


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
            model = self._fit(make_head, features, labels, ids, encode_views, settings, seed)
            self._fitted = _Fitted(key, model)
            return model

    def _fit(
        self,
        make_head: Callable[[], Head],
        features: np.ndarray,
        labels: Sequence[str],
        ids: Sequence[int],
        encode_views: Callable[[Sequence[int]], np.ndarray],
        settings: DialogueSettings,
        seed: int,
    ) -> ConfidenceModel:
        if len(set(labels)) < 3:
            return PRIOR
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
        return fit_confidence(
            make_head,
            np.asarray(features)[rows],
            [labels[r] for r in rows],
            settings,
            seed=seed,
            query_features=views,
        )
