"""Decode and validate images; every image fastvg handles becomes an RGB uint8 array here.

Greyscale, palette, RGBA and 16-bit images are converted; empty, truncated,
non-image and decompression-bomb inputs are refused with an InvalidImageError
whose message says what was wrong.

What a decode may cost is bounded before anything is decoded: the header gives
the size, a JPEG larger than :data:`MAX_PIXELS` is decoded at 1/2, 1/4 or 1/8
scale (libjpeg's reduced decoding), any other format that large is refused;
conversion to RGB goes in strips, so a decode costs at most about 7 bytes per
decoded pixel (the decoder's buffer plus the RGB result, about 120 MB at the
limit); frames are shrunk to :data:`MAX_FRAME_SIDE` before the decode ends.

Decodes run on the process's :data:`MAX_CONCURRENT_DECODES` decoder threads,
whoever calls :func:`decode_image` (or :func:`load_image`) and from however many
threads: the caller waits for its result. So the memory decodes take at once
is bounded, about MAX_CONCURRENT_DECODES x 7 bytes x MAX_PIXELS (240 MB),
however many requests arrive together, and a server need not add its own
bound; and the large short-lived buffers of decoding are allocated and freed
on those few threads only (glibc keeps a thread's freed memory for that thread:
decoding on 40 request threads held 2 GB). Files are read only when they are
regular files no larger than :data:`MAX_FILE_BYTES`, and never more than that.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import stat
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import cast

import numpy as np
from PIL import Image, UnidentifiedImageError

from fastvg.errors import InvalidImageError

#: Smallest side accepted: below this an encoder sees only a smear.
MIN_SIDE = 16
#: Most pixels decoded from one image (4096 x 4096). A larger JPEG is decoded at 1/2, 1/4 or 1/8 scale;
#: a larger image of any other format is refused from its header, before decoding.
MAX_PIXELS = 4096 * 4096
#: Longest side of a decoded frame: a larger image is shrunk while it is decoded (inside its decode slot),
#: so that no full-size frame outlives the decode. Nothing downstream needs more: the store keeps at most
#: 1024 pixels a side, encoders read 224 to 300. ``max_side=None`` decodes at full size.
MAX_FRAME_SIDE = 2048
#: Largest encoded file accepted, in bytes.
MAX_FILE_BYTES = 64 * 1024 * 1024
#: Decoder threads of a process: the most decodes that run at once (each costs up to about 7 bytes per
#: decoded pixel).
MAX_CONCURRENT_DECODES = 2

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".gif", ".webp", ".tif", ".tiff", ".ppm", ".pgm")
#: The decoders Pillow may use: those of IMAGE_SUFFIXES, no others (EPS would run Ghostscript, and rarely
#: used decoders are where the bugs live).
DECODERS = ("PNG", "JPEG", "BMP", "GIF", "WEBP", "TIFF", "PPM")
_JPEG_FORMATS = ("JPEG", "MPO")  # the JPEG decoder opens phones' multi-picture files as MPO
#: Pixels converted to RGB at a time: conversions go in strips of rows, so they never copy a whole image.
_STRIP_PIXELS = 1 << 20

_DECODER_NAME = "fastvg-decode"
_decoders: ThreadPoolExecutor | None = None
_decoders_lock = threading.Lock()
# Pillow warns from 89 megapixels; the header check (MAX_PIXELS) refuses long before it matters
warnings.filterwarnings("ignore", category=Image.DecompressionBombWarning)
# a damaged EXIF block (edited photos, odd phones) makes Pillow warn on stderr; the orientation is then read as
# 1 (_exif_orientation), and the warning's source line would only puzzle a user
warnings.filterwarnings("ignore", category=UserWarning, module=r"PIL\.TiffImagePlugin")


def _decoder_pool() -> ThreadPoolExecutor:
    """The process's decoder threads (started on first use)."""
    global _decoders
    with _decoders_lock:
        if _decoders is None:
            _decoders = ThreadPoolExecutor(MAX_CONCURRENT_DECODES, thread_name_prefix=_DECODER_NAME)
        return _decoders


def _no_decoders_in_child() -> None:
    """A forked child has none of its parent's threads: it starts its own decoders when it needs them."""
    global _decoders, _decoders_lock
    _decoders, _decoders_lock = None, threading.Lock()


os.register_at_fork(after_in_child=_no_decoders_in_child)


def _megapixels(n: int) -> str:
    return f"{n / 1e6:.1f} megapixels"


def _open(data: bytes) -> Image.Image:
    """Pillow's lazy open (header only), restricted to :data:`DECODERS`."""
    return Image.open(io.BytesIO(data), formats=DECODERS)


def _multi_scan(data: bytes) -> bool:
    """Whether a JPEG has several scans (progressive, or components in separate scans).

    libjpeg then buffers the whole image's coefficients at full size, whatever
    scale it decodes at. In entropy-coded data a 0xFF byte is always followed by
    0x00 or a restart marker, so every FF DA in the file is a start of scan.
    """
    first = data.find(b"\xff\xda")
    return first >= 0 and data.find(b"\xff\xda", first + 2) >= 0


def _plan(img: Image.Image, data: bytes, name: str, max_side: int | None) -> None:
    """Check an opened (not yet decoded) image's size, and set a JPEG's reduced decoding.

    Raises InvalidImageError for images too small, or too large to decode within MAX_PIXELS.
    """
    w, h = img.size
    if w == 0 or h == 0:
        raise InvalidImageError(f"{name} is empty (0 pixels). Show me the object first.")
    if w < MIN_SIDE or h < MIN_SIDE:
        raise InvalidImageError(f"{name} is {w} x {h} pixels; it needs at least {MIN_SIDE} x {MIN_SIDE}.")
    too_large = (
        f"{name} is {w} x {h} pixels ({_megapixels(w * h)}); the limit is {_megapixels(MAX_PIXELS)} "
        f"(for example {int(MAX_PIXELS**0.5)} x {int(MAX_PIXELS**0.5)})."
    )
    if img.format not in _JPEG_FORMATS:
        if w * h > MAX_PIXELS:
            raise InvalidImageError(f"{too_large} Resize it first, or save it as a JPEG.")
        return
    fits = [s for s in (1, 2, 4, 8) if -(-w // s) * -(-h // s) <= MAX_PIXELS]
    if not fits:
        raise InvalidImageError(f"{too_large} Resize it first.")
    if w * h > MAX_PIXELS and _multi_scan(data):
        raise InvalidImageError(
            f"{too_large} A progressive JPEG is decoded whole; resize it first, or save it as a baseline JPEG."
        )
    scale = fits[0]
    if max_side is not None:  # decode no finer than needed to shrink to max_side afterwards
        while scale < 8 and -(-max(w, h) // (2 * scale)) >= max_side:
            scale *= 2
    if scale > 1:
        img.draft(None, (max(1, w // scale), max(1, h // scale)))
        if img.size[0] * img.size[1] > MAX_PIXELS:
            raise InvalidImageError(f"{too_large} Resize it first.")


def _reason(exc: BaseException) -> str:
    """Why Pillow could not read an image, in words: no exception class names or object reprs."""
    if isinstance(exc, UnidentifiedImageError):
        return "not a format Pillow knows"
    text = re.sub(r"<[^<>]* at 0x[0-9a-fA-F]+>", "the data", str(exc)).strip()
    return text or "the data is damaged"


def image_size(data: bytes, name: str = "image") -> tuple[int, int]:
    """(width, height) from an image's header, decoding nothing. Raises InvalidImageError when unreadable."""
    try:
        with _open(data) as img:
            return img.size
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, Image.DecompressionBombError) as exc:
        raise InvalidImageError(f"{name} is not a readable image ({_reason(exc)}); give a PNG or JPEG file.") from None


def decode_image(data: bytes, name: str = "image", *, max_side: int | None = MAX_FRAME_SIDE) -> np.ndarray:
    """Decode encoded image bytes (PNG, JPEG, ...) to an RGB uint8 array (h, w, 3).

    The header is checked before anything is decoded (see the module's doc);
    at most MAX_PIXELS are decoded. max_side: shrink the result to at most that
    many pixels on its long side (LANCZOS), inside the decode slot, so that the
    full-size pixels never outlive it; a large JPEG is then decoded at the
    coarsest scale that still gives max_side. None: keep the decoded size.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise InvalidImageError(f"{name} must be the bytes of an image file, got {type(data).__name__}.")
    if not data:
        raise InvalidImageError(f"{name} is empty (0 bytes); give a PNG or JPEG image.")
    if len(data) > MAX_FILE_BYTES:
        raise InvalidImageError(f"{name} is {len(data) / 2**20:.0f} MiB; the limit is {MAX_FILE_BYTES // 2**20} MiB.")
    data = bytes(data)
    if threading.current_thread().name.startswith(_DECODER_NAME):
        return _decode(data, name, max_side)
    return _decoder_pool().submit(_decode, data, name, max_side).result()


def _decode(data: bytes, name: str, max_side: int | None) -> np.ndarray:
    """decode_image's work, run on a decoder thread."""
    try:
        img = _open(data)
        try:
            _plan(img, data, name, max_side)
            turn = _exif_orientation(img)
            img.load()
            frame = upright(to_rgb_array(img, name), turn)
        finally:
            img.close()  # frees the decoder's buffer now, not when the garbage collector gets to it
    except InvalidImageError:
        raise
    except Image.DecompressionBombError as exc:
        raise InvalidImageError(f"{name} is too large to decode safely ({exc}).") from None
    except MemoryError:
        raise InvalidImageError(f"{name} is too large to decode with the memory available.") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, EOFError) as exc:
        raise InvalidImageError(f"{name} is not a readable image ({_reason(exc)}); give a PNG or JPEG file.") from None
    return fit_within(frame, max_side) if max_side is not None else frame


#: EXIF orientation tag (0x0112): how the camera held the sensor, 1 = as stored.
_ORIENTATION_TAG = 0x0112


def _exif_orientation(img: Image.Image) -> int:
    """The EXIF orientation of an opened image (1 when it has none or it is unreadable)."""
    try:
        value = img.getexif().get(_ORIENTATION_TAG, 1)
    except Exception:  # a damaged EXIF block must not refuse an image whose pixels are fine
        return 1
    return value if isinstance(value, int) and 1 <= value <= 8 else 1


def upright(frame: np.ndarray, orientation: int) -> np.ndarray:
    """The frame as a person sees it: a phone photo's pixels turned by its EXIF orientation (1 to 8).

    Phones store the sensor's pixels and a tag that says how to turn them; browsers and
    viewers honour the tag, so boxes and points a person gives refer to the turned image,
    and an object taught sideways would not match the same object upright.
    """
    if orientation == 2:
        out = frame[:, ::-1]
    elif orientation == 3:
        out = frame[::-1, ::-1]
    elif orientation == 4:
        out = frame[::-1]
    elif orientation == 5:
        out = frame.transpose(1, 0, 2)
    elif orientation == 6:
        out = np.rot90(frame, -1)
    elif orientation == 7:
        out = np.rot90(frame, 2).transpose(1, 0, 2)
    elif orientation == 8:
        out = np.rot90(frame, 1)
    else:
        return frame
    return np.ascontiguousarray(out)


def read_file(path: str | Path, limit: int = MAX_FILE_BYTES, what: str = "image file") -> bytes:
    """The bytes of a regular file of at most limit bytes, reading no more than limit + 1 of them.

    Devices (/dev/zero), pipes and folders are refused without reading; a file
    whose size is over the limit (a sparse 2 GiB file) is refused from its size.
    Raises InvalidImageError with a message that says what to give instead.
    """
    p = Path(path)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; it changes nothing for regular files
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise InvalidImageError(f"No such {what}: {p}.") from None
    except IsADirectoryError:
        raise InvalidImageError(f"{p} is a folder, not an {what}.") from None
    except OSError as exc:
        raise InvalidImageError(f"Cannot read {p}: {exc.strerror}.") from None
    except ValueError:  # a NUL byte in the path
        raise InvalidImageError(f"{str(p)!r} is not a usable file name; give the path of a PNG or JPEG file.") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise InvalidImageError(f"{p} is a folder, not an {what}.")
        if not stat.S_ISREG(st.st_mode):
            raise InvalidImageError(f"{p} is not a regular file (a device, pipe or socket); give an {what}.")
        too_big = f"{p} is larger than the limit of {limit // 2**20} MiB; give a smaller {what}."
        if st.st_size > limit:
            raise InvalidImageError(too_big)
        chunks: list[bytes] = []
        left = limit + 1  # one byte more than allowed tells a file that grew since fstat
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        data = b"".join(chunks)
    except OSError as exc:
        raise InvalidImageError(f"Cannot read {p}: {exc.strerror}.") from None
    finally:
        os.close(fd)
    if len(data) > limit:
        raise InvalidImageError(too_big)
    return data


def load_image(path: str | Path, *, max_side: int | None = MAX_FRAME_SIDE) -> np.ndarray:
    """Read an image file to an RGB uint8 array, with the checks of :func:`read_file` and :func:`decode_image`."""
    p = Path(path)
    return decode_image(read_file(p), name=str(p), max_side=max_side)


def load_cutout(path: str | Path, *, max_side: int | None = MAX_FRAME_SIDE) -> np.ndarray | None:
    """A cut-out object: an image file with transparent pixels as straight (not premultiplied) RGBA uint8,
    upright and of the shape :func:`load_image` gives, after its checks; None when every pixel is opaque.

    load_image composites alpha on white, which suits a frame; a cut-out is pasted on a scene by its own
    alpha instead (``fastvg evaluate-scenes``), and its edge pixels must not carry that white.
    """
    p = Path(path)
    return decode_cutout(read_file(p), name=str(p), max_side=max_side)


def decode_cutout(data: bytes, name: str = "image", *, max_side: int | None = MAX_FRAME_SIDE) -> np.ndarray | None:
    """:func:`load_cutout` of an image file's bytes (read once, so a caller can decode_image them when None)."""
    try:
        with _open(data) as head:  # the header only: an opaque image is not decoded here
            if head.mode not in ("RGBA", "LA", "PA") and "transparency" not in head.info:
                return None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, EOFError):
        pass  # decode_image words the refusal
    frame = decode_image(data, name=name, max_side=max_side)  # every check; the shape to match
    img = _open(data)
    try:
        turn = _exif_orientation(img)
        rgba = upright(np.asarray(img.convert("RGBA"), dtype=np.uint8), turn)
    finally:
        img.close()
    if int(rgba[..., 3].min()) == 255:
        return None
    h, w = frame.shape[:2]
    if rgba.shape[:2] != (h, w):
        rgba = np.asarray(Image.fromarray(rgba).resize((w, h), Image.Resampling.BILINEAR), dtype=np.uint8)
    return np.ascontiguousarray(rgba)


def to_rgb_array(img: Image.Image, name: str = "image") -> np.ndarray:
    """Convert any PIL image mode to an RGB uint8 array (16-bit scaled, alpha composited on white).

    The conversion goes in strips of rows into one preallocated array, so it
    costs the RGB result (3 bytes per pixel) plus one strip, never a converted
    copy of the whole image.
    """
    w, h = img.size
    convert = _strip_converter(img)
    rows = max(1, _STRIP_PIXELS // max(w, 1))
    if rows >= h:
        return validate_frame(convert(img), name)
    out = np.empty((h, w, 3), dtype=np.uint8)
    for top in range(0, h, rows):
        out[top : top + rows] = convert(img.crop((0, top, w, min(h, top + rows))))
    return validate_frame(out, name)


def _strip_converter(img: Image.Image):  # -> Callable[[Image.Image], np.ndarray]
    """A function turning a strip of img (same mode) into RGB uint8 rows, scaled as the whole image needs."""
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        hi = cast("tuple[float, float]", img.getextrema())[1]
        top = 65535.0 if float(hi) > 255 else 255.0  # 8-bit content in a 16-bit file stays as it is

        def grey16(strip: Image.Image) -> np.ndarray:
            arr = np.asarray(strip, dtype=np.float64)
            grey = np.clip(arr / top * 255.0 + 0.5, 0, 255).astype(np.uint8)
            return np.repeat(grey[:, :, None], 3, axis=2)

        return grey16
    if img.mode == "F":
        lo, hi = (float(v) for v in cast("tuple[float, float]", img.getextrema()))
        if not (np.isfinite(lo) and np.isfinite(hi)):  # NaN or inf somewhere: find the finite range
            arr = np.asarray(img, dtype=np.float32)
            finite = arr[np.isfinite(arr)]
            lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)

        def grey_float(strip: Image.Image) -> np.ndarray:
            arr = np.asarray(strip, dtype=np.float64)
            grey = np.nan_to_num((arr - lo) / (hi - lo or 1.0) * 255.0, nan=0.0, posinf=255.0, neginf=0.0)
            return np.repeat(np.clip(grey, 0, 255).astype(np.uint8)[:, :, None], 3, axis=2)

        return grey_float
    if img.mode in ("RGBA", "LA", "PA") or (img.mode == "P" and "transparency" in img.info):

        def on_white(strip: Image.Image) -> np.ndarray:
            rgba = strip.convert("RGBA")
            white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
            return np.asarray(Image.alpha_composite(white, rgba).convert("RGB"), dtype=np.uint8)

        return on_white

    def rgb(strip: Image.Image) -> np.ndarray:
        return np.asarray(strip.convert("RGB"), dtype=np.uint8)

    return rgb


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


def fit_within(frame: np.ndarray, max_side: int) -> np.ndarray:
    """An RGB frame shrunk (LANCZOS, aspect kept) so that its long side is at most max_side; unchanged if it is."""
    h, w = frame.shape[:2]
    if max(h, w) <= max_side:
        return frame
    scale = max_side / max(h, w)
    img = Image.fromarray(frame)
    return np.asarray(
        img.resize((max(1, round(w * scale)), max(1, round(h * scale))), Image.Resampling.LANCZOS), dtype=np.uint8
    )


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

    files = [
        p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in IMAGE_SUFFIXES
    ]
    return sorted(files, key=natural)
