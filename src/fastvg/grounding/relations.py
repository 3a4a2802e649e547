"""Spatial words from boxes: where in the frame (left, middle, right), what is left / right of an object.

Seen from the camera, as the frame shows it (a mirrored selfie camera mirrors
these too). Pure functions of detections; the policy words the answers.
"""

from __future__ import annotations

from collections.abc import Sequence

from fastvg.grounding.types import Detection

SIDES = ("left", "middle", "right")


def horizontal_place(det: Detection, width: int) -> str:
    """ "left", "middle" or "right": the third of the frame's width that holds the box's centre."""
    cx = det.centre[0]
    if cx < width / 3.0:
        return "left"
    if cx >= 2.0 * width / 3.0:
        return "right"
    return "middle"


def neighbour(anchor: Detection, others: Sequence[Detection], side: str) -> Detection | None:
    """The detection nearest the anchor on one side ("left" or "right"), by its centre; None when there is none.

    A detection counts as left of the anchor when its centre is left of the
    anchor's centre; the nearest is the one with the closest centre along x,
    ties broken by the vertical distance.
    """
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    ax, ay = anchor.centre
    sign = -1.0 if side == "left" else 1.0
    candidates = [d for d in others if d is not anchor and d.box != anchor.box and sign * (d.centre[0] - ax) > 0]
    if not candidates:
        return None
    return min(candidates, key=lambda d: (abs(d.centre[0] - ax), abs(d.centre[1] - ay)))


def nearest_to(detections: Sequence[Detection], x: float, y: float) -> Detection | None:
    """The detection whose box centre is nearest (x, y); None when there are none."""
    if not detections:
        return None
    return min(detections, key=lambda d: (d.centre[0] - x) ** 2 + (d.centre[1] - y) ** 2)
