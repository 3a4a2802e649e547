"""Class-agnostic region proposals: where in a frame something stands out from the background.

The background is learned from the frame itself: its border strip (objects on
a table rarely fill the border) gives a robust centre and spread (median and
MAD) of four per-pixel features, the smoothed Lab colour and the local
contrast of the lightness (so a textured background is told apart from the
smooth inside of an object photo as well as a plain one). A pixel is
foreground when one feature lies further from the border's centre than the
border's own pixels mostly do (a multiple of the border's 90th percentile
distance: no constant fitted to a data set). Connected foreground regions,
holes filled, give the boxes. Two smoothing scales are tried (fine textures and
coarse ones); duplicates are merged. Costs a few milliseconds on a 640 x 480
frame: the frame is analysed at :data:`WORK_SIDE` pixels on its long side.

Nothing here knows about labels: the detector scores the crops of these boxes
with the agent's head and keeps the ones the head recognises.
"""
from __future__ import annotations

import cv2
import numpy as np

from fastvg.grounding.types import Box, box_area, intersection, iou

#: Long side, in pixels, at which the frame is analysed (speed; boxes are scaled back).
WORK_SIDE = 320
#: Smallest region kept, as a share of the frame's area.
MIN_AREA = 0.008
#: Largest region kept as a proposal, as a share of the frame's area (bigger is the whole frame).
MAX_AREA = 0.85
#: Border strip, as a share of the shorter side.
BORDER = 0.04
#: A pixel is foreground when its distance exceeds this multiple of the border's 90th percentile.
MARGIN = 1.6
#: The quantile of the border's distances that the threshold multiplies (robust to objects on a quarter of it).
BORDER_QUANTILE = 0.75
#: Multiples of the threshold tried (a stricter one separates objects that touch).
STRICTNESS = (1.0, 2.0)
#: Erosions (pixels at WORK_SIDE) that split regions joined by a seam before their boxes are taken.
SPLIT_ERODE = (0, 3)
#: Gaussian smoothing scales (in pixels at WORK_SIDE) of the two passes.
#: How far (in sigmas) the contrast spills over an edge: the radii of its two windows, 3 sigma + 6 sigma.
SPILL = 9.0
SIGMAS = (1.5, 5.0)


def _features(lab: np.ndarray, sigma: float) -> np.ndarray:
    """(h, w, 4) smoothed L, a, b and the local standard deviation of L at one scale."""
    k = int(2 * round(3 * sigma) + 1)
    smooth = cv2.GaussianBlur(lab, (k, k), sigma)
    lum = lab[:, :, 0]
    mean = cv2.GaussianBlur(lum, (k, k), sigma)
    sq = cv2.GaussianBlur(lum * lum, (k, k), sigma)
    std = np.sqrt(np.maximum(sq - mean * mean, 0.0))
    # contrast measured over a wider window than the colour, so a texture's period is inside it
    k2 = 2 * k + 1
    std = cv2.GaussianBlur(std, (k2, k2), 2 * sigma)
    return np.dstack([smooth, std[:, :, None]]).astype(np.float32)


def _border_mask(h: int, w: int) -> np.ndarray:
    b = max(2, int(round(BORDER * min(h, w))))
    mask = np.zeros((h, w), dtype=bool)
    mask[:b, :] = mask[-b:, :] = True
    mask[:, :b] = mask[:, -b:] = True
    return mask


def foreground_masks(frame: np.ndarray, sigma: float,
                     strictness: tuple[float, ...] = STRICTNESS) -> list[np.ndarray]:
    """Boolean (h, w) masks of the pixels unlike the frame's border at one smoothing scale, one per strictness.

    strictness: multiples of the threshold (higher: fewer pixels, so objects that touch come apart).
    """
    lab = cv2.cvtColor(frame, cv2.COLOR_RGB2LAB).astype(np.float32)
    feats = _features(lab, sigma)
    h, w = frame.shape[:2]
    ring = _border_mask(h, w)
    border = feats[ring]
    centre = np.median(border, axis=0)
    spread = 1.4826 * np.median(np.abs(border - centre), axis=0)
    # a floor on the spread: a perfectly flat border would make JPEG noise look like objects
    spread = np.maximum(spread, np.array([2.0, 1.5, 1.5, 1.0], dtype=np.float32))
    signed = (feats - centre) / spread
    colour_dist = np.abs(signed[:, :, :3]).max(axis=2)
    contrast = signed[:, :, 3]
    base = MARGIN * max(float(np.quantile(np.maximum(colour_dist, np.abs(contrast))[ring], BORDER_QUANTILE)), 2.0)
    # the contrast is measured over a window, so its mask spills over an edge by about the window's radius:
    # outwards where the object is the busier side (plain background), inwards where the background is
    # (a texture); shrink the first and grow the second by that radius to put the edge back in place
    rb = max(1, int(round(SPILL * sigma)))
    rc = max(1, int(round(3 * sigma)))
    shrink = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rb + 1, 2 * rb + 1))
    grow = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rc + 1, 2 * rc + 1))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    masks = []
    for strict in strictness:
        limit = strict * base
        busier = cv2.erode((contrast > limit).astype(np.uint8), shrink)
        calmer = cv2.dilate((contrast < -limit).astype(np.uint8), grow)
        mask = ((colour_dist > limit) | busier.astype(bool) | calmer.astype(bool)).astype(np.uint8)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
        masks.append(mask)
    return masks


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
    inside = [o for o in others if o != box and intersection(o, box) >= 0.9 * box_area(o)
              and box_area(o) < 0.9 * box_area(box)]
    return any(iou(a, b) < 0.1 and intersection(a, b) < 0.2 * min(box_area(a), box_area(b))
               for i, a in enumerate(inside) for b in inside[i + 1:])


def propose(frame: np.ndarray, max_boxes: int = 8) -> list[Box]:
    """Up to max_boxes candidate object boxes (x0, y0, x1, y1) in pixels of frame.

    frame: RGB uint8 (h, w, 3). Single regions come first, largest first;
    boxes that hold several of the others (objects side by side that the
    masks joined) come last. The whole frame is never among them (the
    detector adds it where it needs it).
    """
    h, w = frame.shape[:2]
    scale = min(1.0, WORK_SIDE / max(h, w))
    small = frame if scale == 1.0 else cv2.resize(frame, (max(1, round(w * scale)), max(1, round(h * scale))),
                                                  interpolation=cv2.INTER_AREA)
    sh, sw = small.shape[:2]
    area = sh * sw
    found: list[Box] = []
    for sigma in SIGMAS:
        for mask in foreground_masks(small, sigma):
            for erode in SPLIT_ERODE:
                for b in _boxes_of(mask, erode):
                    if MIN_AREA * area <= box_area(b) <= MAX_AREA * area:
                        found.append(b)
    found.sort(key=box_area, reverse=True)
    found = dedupe(found)
    groups = [b for b in found if covers_several(b, found)]
    ordered = [b for b in found if b not in groups] + groups
    inv = 1.0 / scale
    out = []
    for b in ordered[:max_boxes]:
        out.append((max(0, int(b[0] * inv)), max(0, int(b[1] * inv)),
                    min(w, int(np.ceil(b[2] * inv))), min(h, int(np.ceil(b[3] * inv)))))
    return out
