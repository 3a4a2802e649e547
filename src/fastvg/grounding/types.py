"""The value types of grounding: a box in pixels and a detection (label, score, box)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypedDict

from fastvg.errors import FastvgError

#: (x0, y0, x1, y1) in pixels of a frame, x0 < x1 and y0 < y1, x1 / y1 exclusive.
Box = tuple[int, int, int, int]


class Pointing(TypedDict, total=False):
    """What "this" is, as Agent.respond's keyword arguments: a point (x, y) or a box (x0, y0, x1, y1), or neither."""

    point: tuple[float, float]
    box: tuple[float, float, float, float]


@dataclass(frozen=True)
class Detection:
    """One learned object found in a frame.

    label: the learned label; score: the agent's confidence for that label on
    the region's crop (the number the dialogue's tiers read); box: (x0, y0, x1,
    y1) in pixels of the frame that was given; tier: the dialogue tier of the
    score ("sure", "likely", "unsure"), as the agent computed it.
    """

    label: str
    score: float
    box: Box
    tier: str | None = None

    @property
    def centre(self) -> tuple[float, float]:
        """(x, y) of the box's centre."""
        x0, y0, x1, y1 = self.box
        return (x0 + x1) / 2.0, (y0 + y1) / 2.0

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form, as the HTTP API returns it."""
        return {"label": self.label, "score": self.score, "box": list(self.box), "tier": self.tier}


def box_area(box: Box) -> int:
    """Pixels inside a box."""
    return max(0, box[2] - box[0]) * max(0, box[3] - box[1])


def intersection(a: Box, b: Box) -> int:
    """Pixels in both boxes."""
    return box_area((max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3])))


def iou(a: Box, b: Box) -> float:
    """Intersection over union of two boxes (0 when both are empty)."""
    inter = intersection(a, b)
    union = box_area(a) + box_area(b) - inter
    return inter / union if union > 0 else 0.0


def contains(box: Box, x: float, y: float) -> bool:
    """Whether the point (x, y) lies inside the box."""
    return box[0] <= x < box[2] and box[1] <= y < box[3]


def clip_box(box: Sequence[float], width: int, height: int) -> Box:
    """A box rounded to whole pixels and clipped to a width x height frame; FastvgError when nothing is left."""
    if len(box) != 4:
        raise FastvgError(f"A box has four numbers (x0, y0, x1, y1), got {len(box)}.")
    x0, y0, x1, y1 = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
        raise FastvgError(f"A box is four finite numbers in pixels, got ({x0:g}, {y0:g}, {x1:g}, {y1:g}).")
    if x1 < x0:
        x0, x1 = x1, x0
    if y1 < y0:
        y0, y1 = y1, y0
    if round(x1) - round(x0) < 1 or round(y1) - round(y0) < 1:
        raise FastvgError(
            f"The box ({x0:g}, {y0:g}, {x1:g}, {y1:g}) is empty; give two corners at least a pixel apart."
        )
    out = (max(0, round(x0)), max(0, round(y0)), min(width, round(x1)), min(height, round(y1)))
    if out[2] - out[0] < 1 or out[3] - out[1] < 1:
        raise FastvgError(
            f"The box ({x0:g}, {y0:g}, {x1:g}, {y1:g}) lies outside the {width} x {height} frame; give one inside it."
        )
    return out


def parse_box(text: str) -> tuple[float, float, float, float]:
    """ "X0 Y0 X1 Y1" or "x0,y0,x1,y1" -> four numbers; FastvgError with the expected form otherwise."""
    parts = text.replace(",", " ").split()
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise FastvgError(f"A box is four numbers X0 Y0 X1 Y1 in pixels, got {text!r}.")
    return values[0], values[1], values[2], values[3]


def parse_pointing(text: str) -> tuple[tuple[float, float] | None, tuple[float, float, float, float] | None]:
    """ "X Y" -> (point, None); "X0 Y0 X1 Y1" -> (None, box); commas allowed. FastvgError for anything else."""
    parts = text.replace(",", " ").split()
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if not all(math.isfinite(v) for v in values):
        values = ()  # inf / nan: not a pixel
    if len(values) == 2:
        return (values[0], values[1]), None
    if len(values) == 4:
        return None, (values[0], values[1], values[2], values[3])
    raise FastvgError(f"Point with two numbers X Y or a box with four, X0 Y0 X1 Y1, in pixels; got {text!r}.")


def pointing_fields(x: object = None, y: object = None, box: str | Sequence[float] | None = None) -> Pointing:
    """respond()'s point / box from an API's optional fields: x and y together, or box ("x0,y0,x1,y1"), or none.

    FastvgError (the user's mistake, with what to send instead) for x without y, both a point and a box,
    or a box that is not four numbers.
    """
    if (x is None) != (y is None):
        raise FastvgError("Give both x and y (a pixel of the image), or neither.")
    if x is not None and box is not None:
        raise FastvgError("Give a point (x and y) or a box, not both.")
    try:
        if x is not None:
            return {"point": (float(x), float(y))}  # type: ignore[arg-type]  # str, int or float from a form
        if box is None:
            return {}
        values = parse_box(box) if isinstance(box, str) else tuple(float(v) for v in box)
    except (TypeError, ValueError):
        raise FastvgError("x, y and the box's four values are numbers: pixels of the image.") from None
    if len(values) != 4:
        raise FastvgError(f"A box is four numbers x0, y0, x1, y1 in pixels, got {len(values)}.")
    return {"box": (values[0], values[1], values[2], values[3])}
