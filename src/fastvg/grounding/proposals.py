"""Class-agnostic region proposals: where in a frame something stands out from the background.

The background is learned from the frame itself: the colours of its border
strip (objects on a table rarely fill the border), as a 3-D colour histogram,
whatever they are: plain, two-coloured (stripes, tiles), a blend. A pixel is
foreground when its colour is rare on the border; nothing is smoothed across
edges, so the boxes sit where the objects' edges are. Connected foreground
regions give the boxes; a second pass on the mask shrunk by a few pixels
splits regions that touch along a seam (two objects side by side), and boxes
that hold several others (a group the first pass joined) come last. No
threshold is fitted to a data set: the only numbers are the histogram's bin
width (noise), the share of border pixels a colour needs to be background, and
sizes as shares of the frame.

Costs a few milliseconds on a 640 x 480 frame (docs/grounding.md). Nothing
here knows about labels: the detector scores the crops of these boxes with the
agent's head and keeps the ones the head recognises.
"""

from __future__ import annotations

import cv2
import numpy as np

from fastvg.grounding.types import Box, box_area, intersection, iou

#: Longest side, in pixels, at which the frame is analysed (bigger frames are shrunk; boxes are scaled back).
WORK_SIDE = 640
#: Smallest region kept, as a share of the frame's area.
MIN_AREA = 0.008
#: Largest region kept as a proposal, as a share of the frame's area (bigger is the whole frame).
MAX_AREA = 0.85
#: Border strip, as a share of the shorter side.
BORDER = 0.04
#: Erosions (pixels at WORK_SIDE) that split regions joined by a seam before their boxes are taken.
SPLIT_ERODE = (0, 3)
#: Levels per RGB channel of the border's colour histogram.
COLOUR_BINS = 32
#: Shares of the border's pixels a colour needs to count as background, one mask each: the first keeps
#: every colour the border shows; the second lets an object that touches the border (so its colours
#: are on it too, but on a small part) stand out.
COLOUR_SHARES = (0.002, 0.05)


def _border_mask(h: int, w: int) -> np.ndarray:
    b = max(2, round(BORDER * min(h, w)))
    mask = np.zeros((h, w), dtype=bool)
    mask[:b, :] = mask[-b:, :] = True
    mask[:, :b] = mask[:, -b:] = True
    return mask


def _max3(hist: np.ndarray) -> np.ndarray:
    """3 x 3 x 3 maximum filter of a 3-D histogram (a colour seen on the border covers its neighbour bins)."""
    out = hist.copy()
    for axis in range(3):
        shifted = out.copy()
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(1, None), slice(None, -1)
        shifted[tuple(lo)] = np.maximum(shifted[tuple(lo)], out[tuple(hi)])
        shifted[tuple(hi)] = np.maximum(shifted[tuple(hi)], out[tuple(lo)])
        out = shifted
    return out


def colour_mask(frame: np.ndarray, share: float = 0.002, close: bool = True) -> np.ndarray:
    """uint8 (h, w) mask of the pixels whose colour the frame's border hardly shows.

    The border's colours, as a 3-D histogram (:data:`COLOUR_BINS` per channel,
    each bin widened to its neighbours for noise), are the background: plain,
    two-coloured (stripes, tiles) or a blend alike. A pixel is foreground when
    its colour has less than ``share`` of the border's pixels. The edges stay
    where they are: nothing is smoothed across them.
    """
    bins = COLOUR_BINS
    img = cv2.GaussianBlur(frame, (3, 3), 0) if close else frame
    q = (img // (256 // bins)).astype(np.int32)
    idx = (q[:, :, 0] * bins + q[:, :, 1]) * bins + q[:, :, 2]
    h, w = frame.shape[:2]
    ring = _border_mask(h, w)
    hist = np.bincount(idx[ring], minlength=bins**3).reshape(bins, bins, bins).astype(np.float32)
    seen = _max3(hist).reshape(-1)[idx] >= share * ring.sum()
    mask = (~seen).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    if not close:
        return mask
    return cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))


def _boxes_of(mask: np.ndarray, erode: int = 0) -> list[Box]:
    """Bounding boxes of the connected regions of a mask (outer contours: holes do not split a region).

    erode: first shrink the mask by this many pixels, so that regions joined by
    a thin seam (two objects side by side) come apart; the boxes grow back by as much.
    """
    if erode:
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * erode + 1, 2 * erode + 1))
        mask = cv2.erode(mask, disc)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    h, w = mask.shape[:2]
    boxes = []
    for c in contours:
        x, y, bw, bh = cv2.boundingRect(c)
        boxes.append((max(0, x - erode), max(0, y - erode), min(w, x + bw + erode), min(h, y + bh + erode)))
    return boxes


def dedupe(boxes: list[Box], overlap: float = 0.8) -> list[Box]:
    """Boxes in order, without those that overlap an earlier one by IoU >= overlap."""
    kept: list[Box] = []
    for b in boxes:
        if all(iou(b, k) < overlap for k in kept):
            kept.append(b)
    return kept


def covers_several(box: Box, others: list[Box]) -> bool:
    """Whether box holds two or more of the others that do not overlap each other: a group, not one object."""
    inside = [
        o
        for o in others
        if o != box and intersection(o, box) >= 0.9 * box_area(o) and box_area(o) < 0.9 * box_area(box)
    ]
    return any(
        iou(a, b) < 0.1 and intersection(a, b) < 0.2 * min(box_area(a), box_area(b))
        for i, a in enumerate(inside)
        for b in inside[i + 1 :]
    )


def propose(frame: np.ndarray, max_boxes: int = 8, work_side: int = WORK_SIDE) -> list[Box]:
    """Up to max_boxes candidate object boxes (x0, y0, x1, y1) in pixels of frame.

    work_side: the longest side the frame is analysed at (smaller is cheaper and coarser;
    fewshot.views looks for a frame's one central object at the encoder's input side).

    frame: RGB uint8 (h, w, 3). Single regions come first, largest first,
    those of the unsmoothed mask after them; boxes that hold several of the
    others (objects side by side that the masks joined) come last. The whole frame is never among them (the
    detector adds it where it needs it).
    """
    h, w = frame.shape[:2]
    scale = min(1.0, work_side / max(h, w))
    small = (
        frame
        if scale == 1.0
        else cv2.resize(frame, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    )
    sh, sw = small.shape[:2]
    area = sh * sw

    def boxes(masks: list[np.ndarray]) -> list[Box]:
        out = [
            b
            for mask in masks
            for erode in SPLIT_ERODE
            for b in _boxes_of(mask, erode)
            if MIN_AREA * area <= box_area(b) <= MAX_AREA * area
        ]
        return dedupe(sorted(out, key=box_area, reverse=True))

    found = boxes([colour_mask(small, share) for share in COLOUR_SHARES])
    # the same colours without smoothing or closing: a thin line of background between two objects
    # survives there, so objects side by side come apart; their boxes rank after the first ones
    fine = [
        b for b in boxes([colour_mask(small, COLOUR_SHARES[0], close=False)]) if all(iou(b, f) < 0.8 for f in found)
    ]
    groups = [b for b in found if covers_several(b, found)]
    ordered = [b for b in found if b not in groups] + fine + groups
    inv = 1.0 / scale
    out = []
    for b in ordered[:max_boxes]:
        out.append(
            (
                max(0, int(b[0] * inv)),
                max(0, int(b[1] * inv)),
                min(w, int(np.ceil(b[2] * inv))),
                min(h, int(np.ceil(b[3] * inv))),
            )
        )
    return out
