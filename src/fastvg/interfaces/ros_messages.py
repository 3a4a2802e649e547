"""ROS messages <-> numpy, without ROS: what `fastvg ros` needs to read a camera driver's images.

Messages are read by duck typing (any object with a sensor_msgs/Image's
fields: ``height``, ``width``, ``encoding``, ``is_bigendian``, ``step``,
``data``, optionally ``header``), so this module imports neither rospy nor
cv_bridge and is tested without ROS. Colour encodings (sensor_msgs
image_encodings): rgb8, bgr8, rgba8, bgra8, rgb16, bgr16, rgba16, bgra16,
mono8, mono16, 8UC1, 8UC3 (read as bgr8, as cv_bridge does), 8UC4, 16UC1 and
the four 8-bit Bayer patterns (bayer_rggb8, ...). Depth encodings: 16UC1 /
mono16 (millimetres) and 32FC1 (metres).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

from fastvg.dialogue.policy import Prediction
from fastvg.errors import InvalidImageError

#: encoding -> (channels, dtype, channel order of the colour planes or "mono")
_COLOUR: dict[str, tuple[int, str, str]] = {
    "rgb8": (3, "u1", "rgb"),
    "bgr8": (3, "u1", "bgr"),
    "rgba8": (4, "u1", "rgb"),
    "bgra8": (4, "u1", "bgr"),
    "rgb16": (3, "u2", "rgb"),
    "bgr16": (3, "u2", "bgr"),
    "rgba16": (4, "u2", "rgb"),
    "bgra16": (4, "u2", "bgr"),
    "mono8": (1, "u1", "mono"),
    "mono16": (1, "u2", "mono"),
    "8UC1": (1, "u1", "mono"),
    "8UC3": (3, "u1", "bgr"),
    "8UC4": (4, "u1", "bgr"),
    "16UC1": (1, "u2", "mono"),
}
#: Bayer encoding -> OpenCV conversion code name (the same pairing cv_bridge uses)
_BAYER = {
    "bayer_rggb8": "COLOR_BayerBG2RGB",
    "bayer_bggr8": "COLOR_BayerRG2RGB",
    "bayer_gbrg8": "COLOR_BayerGR2RGB",
    "bayer_grbg8": "COLOR_BayerGB2RGB",
}
_DEPTH = {"16UC1": "u2", "mono16": "u2", "32FC1": "f4"}

COLOUR_ENCODINGS = tuple(_COLOUR) + tuple(_BAYER)
DEPTH_ENCODINGS = tuple(_DEPTH)


def _plane(msg: Any, channels: int, dtype: str, what: str) -> np.ndarray:
    """The message's pixels as (height, width, channels) of dtype, honouring row padding and byte order."""
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise InvalidImageError(f"The {what} message is empty ({width} x {height}).")
    item = np.dtype(dtype).itemsize
    row = width * channels * item
    data = bytes(msg.data) if not isinstance(msg.data, (bytes, bytearray, memoryview)) else msg.data
    if step < row or len(data) < step * (height - 1) + row:
        raise InvalidImageError(
            f"The {what} message is truncated: {width} x {height} {msg.encoding} needs rows of {row} bytes "
            f"(step {step}) but holds {len(data)} bytes."
        )
    if len(data) < step * height:  # a last row without its padding
        data = bytes(data) + bytes(step * height - len(data))
    order: Literal[">", "<"] = ">" if getattr(msg, "is_bigendian", 0) and item > 1 else "<"
    rows = np.frombuffer(data, np.uint8, count=step * height).reshape(height, step)[:, :row]
    return np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order)).reshape(height, width, channels)


def image_to_rgb(msg: Any) -> np.ndarray:
    """A sensor_msgs/Image in a colour or grey encoding as an RGB uint8 array (height, width, 3).

    16-bit images keep their high byte; alpha is dropped.
    """
    enc = str(msg.encoding)
    if enc in _BAYER:
        import cv2

        raw = _plane(msg, 1, "u1", "image")[:, :, 0]
        return np.ascontiguousarray(cv2.cvtColor(raw, getattr(cv2, _BAYER[enc])))
    if enc not in _COLOUR:
        raise InvalidImageError(
            f"Image encoding {enc!r} is not supported; publish one of {', '.join(COLOUR_ENCODINGS)} "
            "(for example with image_proc, or the driver's rgb8/bgr8 topic)."
        )
    channels, dtype, order = _COLOUR[enc]
    px = _plane(msg, channels, dtype, "image")
    if dtype == "u2":
        px = (px >> 8).astype(np.uint8)
    if order == "mono":
        return np.ascontiguousarray(np.repeat(px, 3, axis=2))
    px = px[:, :, :3]
    if order == "bgr":
        px = px[:, :, ::-1]
    return np.ascontiguousarray(px, dtype=np.uint8)


def depth_to_array(msg: Any) -> np.ndarray:
    """A depth sensor_msgs/Image as (height, width): uint16 millimetres (16UC1) or float32 metres (32FC1)."""
    enc = str(msg.encoding)
    if enc not in _DEPTH:
        raise InvalidImageError(
            f"Depth encoding {enc!r} is not supported; publish 16UC1 (millimetres) or 32FC1 (metres), "
            "for example the driver's depth/image_raw or depth_registered topic."
        )
    dtype = _DEPTH[enc]
    px = _plane(msg, 1, dtype, "depth")[:, :, 0]
    return px.astype(np.uint16 if dtype == "u2" else np.float32)


def rgb_to_fields(frame: np.ndarray, encoding: str = "rgb8") -> dict[str, Any]:
    """The fields of a sensor_msgs/Image holding an RGB uint8 frame as rgb8, bgr8 or mono8 (grey frames only)."""
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        raise InvalidImageError(f"Expected an RGB uint8 frame (h, w, 3), got {frame.dtype} {frame.shape}.")
    if encoding == "rgb8":
        px = frame
    elif encoding == "bgr8":
        px = frame[:, :, ::-1]
    elif encoding == "mono8":
        px = frame[:, :, :1]
    else:
        raise InvalidImageError(f"rgb_to_fields writes rgb8, bgr8 or mono8, not {encoding!r}.")
    h, w, c = px.shape
    return {
        "height": h,
        "width": w,
        "encoding": encoding,
        "is_bigendian": 0,
        "step": w * c,
        "data": np.ascontiguousarray(px).tobytes(),
    }


def depth_to_fields(depth: np.ndarray) -> dict[str, Any]:
    """The fields of a sensor_msgs/Image holding a depth map: uint16 -> 16UC1 (mm), float32 -> 32FC1 (m)."""
    if depth.ndim != 2 or depth.dtype not in (np.uint16, np.float32):
        raise InvalidImageError(f"Expected a (h, w) uint16 or float32 depth map, got {depth.dtype} {depth.shape}.")
    enc = "16UC1" if depth.dtype == np.uint16 else "32FC1"
    h, w = depth.shape
    little = np.ascontiguousarray(depth, dtype=depth.dtype.newbyteorder("<"))
    return {
        "height": h,
        "width": w,
        "encoding": enc,
        "is_bigendian": 0,
        "step": w * depth.dtype.itemsize,
        "data": little.tobytes(),
    }


def header_info(msg: Any) -> dict[str, Any]:
    """The header of a message as JSON-ready data: seq, stamp (seconds), frame_id; {} when it has none."""
    header = getattr(msg, "header", None)
    if header is None:
        return {}
    stamp = getattr(header, "stamp", None)
    secs = float(getattr(stamp, "secs", 0)) + float(getattr(stamp, "nsecs", 0)) * 1e-9 if stamp is not None else 0.0
    return {"seq": int(getattr(header, "seq", 0)), "stamp": secs, "frame_id": str(getattr(header, "frame_id", ""))}


def recognition_json(predictions: Sequence[Prediction], frame: dict[str, Any] | None, top: int = 5) -> str:
    """What /fastvg/recognition carries: the best label, its score and tier, the next ones, and which frame.

    {"label": "apple", "score": 0.93, "tier": "sure", "predictions": [{"label":..., "score":..., "tier":...}, ...],
    "frame": {...}}; tier is the dialogue's ("sure", "likely", "unsure", "unknown": show "don't know" for
    unknown, as the chat says it); label, score and tier are null when nothing is taught yet, frame is null
    before the first image.
    """
    best = predictions[0] if predictions else None
    return json.dumps(
        {
            "label": best.label if best else None,
            "score": round(best.score, 6) if best else None,
            "tier": best.tier if best else None,
            "predictions": [{"label": p.label, "score": round(p.score, 6), "tier": p.tier} for p in predictions[:top]],
            "frame": frame,
        },
        ensure_ascii=False,
    )
