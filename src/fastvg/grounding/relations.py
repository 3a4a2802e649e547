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


def beside(anchor: tuple[float, float], other: tuple[float, float], side: str) -> bool:
    """Whether the point other lies on that side ("left" or "right") of the point anchor as a person says it:
    on that side and more beside it than above or below it (|dx| > |dy|).

    Centre left of centre alone would call an object straight above the X "left of" it when its centre is a
    pixel to the left, and the one beside the X would then not be its nearest.
    """
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    dx, dy = other[0] - anchor[0], other[1] - anchor[1]
    return (dx < 0 if side == "left" else dx > 0) and abs(dx) > abs(dy)


def neighbour(anchor: Detection, others: Sequence[Detection], side: str) -> Detection | None:
    """The detection nearest the anchor on one side ("left" or "right"); None when there is none.

    A detection counts when its centre is :func:`beside` the anchor's on that side;
    the nearest is the one whose centre is closest to the anchor's.
    """
    candidates = [
        d for d in others if d is not anchor and d.box != anchor.box and beside(anchor.centre, d.centre, side)
    ]
    if not candidates:
        return None
    ax, ay = anchor.centre
    return min(candidates, key=lambda d: (d.centre[0] - ax) ** 2 + (d.centre[1] - ay) ** 2)


def nearest_to(detections: Sequence[Detection], x: float, y: float) -> Detection | None:
    """The detection whose box centre is nearest (x, y); None when there are none."""
    if not detections:
        return None
    return min(detections, key=lambda d: (d.centre[0] - x) ** 2 + (d.centre[1] - y) ** 2)
