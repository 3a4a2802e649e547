"""Decode and validate images; every image fastvg handles becomes an RGB uint8 array here.

Greyscale, palette, RGBA and 16-bit images are converted; empty, truncated,
non-image and decompression-bomb inputs are refused with an InvalidImageError
whose message says what was wrong.
"""
from __future__ import annotations

import hashlib
import io
import warnings
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from fastvg.errors import InvalidImageError

#: Smallest side accepted: below this an encoder sees only a smear.
MIN_SIDE = 16
#: Largest number of pixels decoded (about 8k x 6k); larger files are refused before decoding.
MAX_PIXELS = 50_000_000
#: Largest encoded file accepted, in bytes.
MAX_FILE_BYTES = 64 * 1024 * 1024

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".gif", ".webp", ".tif", ".tiff", ".ppm", ".pgm")


def decode_image(data: bytes, name: str = "image") -> np.ndarray:
    """Decode encoded image bytes (PNG, JPEG, ...) to an RGB uint8 array (h, w, 3)."""
    if not data:
        raise InvalidImageError(f"{name} is empty (0 bytes); give a PNG or JPEG image.")
    if len(data) > MAX_FILE_BYTES:
        raise InvalidImageError(
            f"{name} is {len(data) / 2**20:.0f} MiB; the limit is {MAX_FILE_BYTES // 2**20} MiB."
        )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data)) as img:
                w, h = img.size
                if w * h > MAX_PIXELS:
                    raise InvalidImageError(
                        f"{name} is {w} x {h} pixels; the limit is {MAX_PIXELS:,} pixels. Resize it first."
                    )
                img.load()
                return to_rgb_array(img, name)
    except InvalidImageError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        raise InvalidImageError(f"{name} is too large to decode safely ({exc}).") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise InvalidImageError(
            f"{name} is not a readable image ({type(exc).__name__}: {exc}); give a PNG or JPEG file."
        ) from None


def load_image(path: str | Path) -> np.ndarray:
    """Read an image file to an RGB uint8 array, with the checks of decode_image."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise InvalidImageError(f"No such image file: {p}") from None
    except IsADirectoryError:
        raise InvalidImageError(f"{p} is a folder, not an image file.") from None
    except OSError as exc:
        raise InvalidImageError(f"Cannot read {p}: {exc.strerror}") from None
    except ValueError:  # a NUL byte in the path
        raise InvalidImageError(f"{str(p)!r} is not a usable file name; give the path of a PNG or JPEG file.") from None
    return decode_image(data, name=str(p))


def to_rgb_array(img: Image.Image, name: str = "image") -> np.ndarray:
    """Convert any PIL image mode to an RGB uint8 array (16-bit scaled, alpha composited on white)."""
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        arr = np.asarray(img, dtype=np.float64)
        top = 65535.0 if arr.max() > 255 else 255.0
        grey = np.clip(arr / top * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return validate_frame(np.stack([grey] * 3, axis=-1), name)
    if img.mode == "F":
        arr = np.asarray(img, dtype=np.float64)
        lo, hi = float(np.nanmin(arr)), float(np.nanmax(arr))
        grey = ((arr - lo) / (hi - lo or 1.0) * 255.0).astype(np.uint8)
        return validate_frame(np.stack([grey] * 3, axis=-1), name)
    if img.mode in ("RGBA", "LA", "PA") or (img.mode == "P" and "transparency" in img.info):
        rgba = img.convert("RGBA")
        white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        img = Image.alpha_composite(white, rgba)
    return validate_frame(np.asarray(img.convert("RGB"), dtype=np.uint8), name)


def validate_frame(frame: object, name: str = "frame") -> np.ndarray:
    """Check that a frame is an RGB uint8 array (h, w, 3) of a usable size; return it contiguous.

    Greyscale (h, w) and RGBA (h, w, 4) uint8 arrays are converted.
    """
    if frame is None:
        raise InvalidImageError(f"No {name}: the camera gave nothing. Show me the object first.")
    if not isinstance(frame, np.ndarray):
        raise InvalidImageError(f"{name} must be a numpy array, got {type(frame).__name__}.")
    if frame.dtype != np.uint8:
        raise InvalidImageError(f"{name} must hold uint8 pixels, got {frame.dtype}.")
    if frame.ndim == 2:
        frame = np.stack([frame] * 3, axis=-1)
    if frame.ndim != 3 or frame.shape[2] not in (3, 4):
        raise InvalidImageError(f"{name} must be (height, width, 3) RGB, got shape {frame.shape}.")
    if frame.shape[2] == 4:
        frame = frame[:, :, :3]
    h, w = frame.shape[:2]
    if h == 0 or w == 0:
        raise InvalidImageError(f"{name} is empty (0 pixels). Show me the object first.")
    if h < MIN_SIDE or w < MIN_SIDE:
        raise InvalidImageError(f"{name} is {w} x {h} pixels; it needs at least {MIN_SIDE} x {MIN_SIDE}.")
    if h * w > MAX_PIXELS:
        raise InvalidImageError(f"{name} is {w} x {h} pixels; the limit is {MAX_PIXELS:,} pixels.")
    return np.ascontiguousarray(frame)


def image_hash(frame: np.ndarray) -> str:
    """Content hash of a frame's pixels (shape included): the key of its cached features."""
    h = hashlib.sha256()
    h.update(f"{frame.shape[0]}x{frame.shape[1]}x{frame.shape[2]}:".encode())
    h.update(np.ascontiguousarray(frame).tobytes())
    return h.hexdigest()


def resize_square(frame: np.ndarray, side: int) -> np.ndarray:
    """Resize an RGB frame to side x side (bilinear, no crop): how SOTA frames were made (224 x 224)."""
    if frame.shape[0] == side and frame.shape[1] == side:
        return frame
    img = Image.fromarray(frame)
    return np.asarray(img.resize((side, side), Image.Resampling.BILINEAR), dtype=np.uint8)


def encode_png(frame: np.ndarray) -> bytes:
    """PNG bytes of an RGB frame: lossless, so a stored image decodes to the same hash."""
    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG", compress_level=1)  # fastest: the tutor waits on it
    return buf.getvalue()


def list_images(folder: Path) -> list[Path]:
    """Image files of one folder, sorted naturally (apple2 before apple10), hidden files skipped."""
    import re

    def natural(p: Path) -> list[object]:
        return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]

    files = [p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")
             and p.suffix.lower() in IMAGE_SUFFIXES]
    return sorted(files, key=natural)
