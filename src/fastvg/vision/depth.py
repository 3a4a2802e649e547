"""The depth-based background filter (SPEC 2.1): keep what is between a near and a far distance, paint the rest white.

The thesis's robot (a Kinect v1) kept the pixels 0.7 to 1.0 m from the sensor
and switched the filter off, because the depth camera sits a few centimetres
beside the RGB camera: an uncorrected depth map is shifted against the colour
frame and cuts the object's edge. :class:`DepthFilter` therefore takes the
correction as parameters: the depth map is resized to the colour frame,
scaled about the frame's centre by ``scale`` and shifted by ``(dx, dy)``
colour pixels before the mask is taken.

Depth comes as ROS publishes it (REP 118): uint16 in millimetres (``16UC1``)
or float32 in metres (``32FC1``). A zero, NaN or infinite depth is no reading
and counts as background, as does any pixel the shifted map does not cover.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastvg.errors import InvalidImageError

#: The thesis's kept range, in metres from the sensor.
DEFAULT_NEAR_M = 0.7
DEFAULT_FAR_M = 1.0
#: The colour that replaces background pixels.
WHITE = 255


def depth_in_metres(depth: np.ndarray) -> np.ndarray:
    """A depth map as float32 metres: integers are millimetres (16UC1), floats already metres (32FC1).

    No reading (0, NaN, inf) becomes NaN.
    """
    if not isinstance(depth, np.ndarray) or depth.ndim != 2:
        shape = getattr(depth, "shape", None)
        raise InvalidImageError(f"A depth map must be a (height, width) array, got shape {shape}.")
    if depth.size == 0:
        raise InvalidImageError("The depth map is empty (0 pixels).")
    if np.issubdtype(depth.dtype, np.integer):
        metres = depth.astype(np.float32) / 1000.0
        metres[depth == 0] = np.nan
        return metres
    if np.issubdtype(depth.dtype, np.floating):
        metres = depth.astype(np.float32, copy=True)
        metres[~np.isfinite(metres) | (metres <= 0)] = np.nan
        return metres
    raise InvalidImageError(f"A depth map must hold uint16 millimetres or float metres, got {depth.dtype}.")


@dataclass(frozen=True)
class DepthFilter:
    """Keep the pixels whose depth is in [near, far] metres; paint the others white.

    dx, dy: shift of the depth map against the colour frame, in colour pixels
    (positive dx moves the depth map right). scale: magnification of the depth
    map about the frame's centre, applied after it is resized to the frame.
    """

    near: float = DEFAULT_NEAR_M
    far: float = DEFAULT_FAR_M
    dx: int = 0
    dy: int = 0
    scale: float = 1.0

    def __post_init__(self) -> None:
        if not (0.0 <= self.near < self.far):
            raise ValueError(f"the depth filter needs 0 <= near < far, got near={self.near} far={self.far}")
        if not self.scale > 0:
            raise ValueError(f"the depth filter's scale must be positive, got {self.scale}")

    def aligned(self, depth: np.ndarray, height: int, width: int) -> np.ndarray:
        """The depth map (metres, NaN where unknown) seen from the colour frame's pixels: (height, width)."""
        metres = depth_in_metres(depth)
        dh, dw = metres.shape
        rows = self._source_index(height, dh, self.dy)
        cols = self._source_index(width, dw, self.dx)
        out = np.full((height, width), np.nan, dtype=np.float32)
        r_ok, c_ok = rows >= 0, cols >= 0
        out[np.ix_(r_ok, c_ok)] = metres[np.ix_(rows[r_ok], cols[c_ok])]
        return out

    def _source_index(self, n: int, n_depth: int, shift: int) -> np.ndarray:
        """For each colour pixel along one axis, the depth pixel it reads (nearest), or -1 when outside."""
        centre = (n - 1) / 2.0
        pos = (np.arange(n, dtype=np.float64) - shift - centre) / self.scale + centre  # colour-frame coordinates
        src = np.floor((pos + 0.5) * n_depth / n).astype(np.int64)  # nearest depth pixel after resizing
        src[(pos < -0.5) | (pos >= n - 0.5) | (src < 0) | (src >= n_depth)] = -1
        return src

    def mask(self, depth: np.ndarray, height: int, width: int) -> np.ndarray:
        """Boolean (height, width): True where the colour pixel is kept."""
        aligned = self.aligned(depth, height, width)
        with np.errstate(invalid="ignore"):
            return (aligned >= self.near) & (aligned <= self.far)

    def apply(self, frame: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """A copy of the RGB frame with every pixel outside [near, far] painted white."""
        if not isinstance(frame, np.ndarray) or frame.ndim != 3:
            raise InvalidImageError(
                f"The depth filter needs an RGB frame (h, w, 3), got {getattr(frame, 'shape', None)}."
            )
        keep = self.mask(depth, frame.shape[0], frame.shape[1])
        out = frame.copy()
        out[~keep] = WHITE
        return out
