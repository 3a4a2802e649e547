"""Memory as a zip: the ImageFolder tree plus manifest.json that `fastvg memory export` writes, zipped.

Export writes the tree with the store's export and zips it. Import reads an
uploaded zip in memory: member names are only parsed for their label folder
(validated as a label), never used as paths, so nothing the client sends
touches the file system except through the store. Members are decoded one at a
time as the import takes them (:class:`ArchiveImages`), each shrunk to the size
the store keeps right after decoding; the sum of the members' pixels (read
from their headers before anything is decoded) is bounded by
:data:`MAX_ARCHIVE_PIXELS`, as their bytes are by :data:`MAX_EXPANDED_BYTES`.
"""

from __future__ import annotations

import io
import json
import tempfile
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np
from PIL import Image

from fastvg.errors import FastvgError, InvalidImageError, InvalidLabelError
from fastvg.memory.imagefolder import one_label_twice
from fastvg.memory.labels import normalise_label
from fastvg.memory.store import MAX_STORED_SIDE, Memory
from fastvg.vision.preprocess import (
    DECODERS,
    IMAGE_SUFFIXES,
    MAX_FILE_BYTES,
    MAX_PIXELS,
    decode_image,
)

#: Most members an imported zip may hold.
MAX_MEMBERS = 20_000
#: Most bytes an imported zip may expand to (a zip bomb is refused before anything is decoded).
MAX_EXPANDED_BYTES = 2 * 1024**3
#: Most pixels an imported zip's images may hold in all, from their headers (about 8,000 frames of
#: 1024 x 1024, what an export of a large memory holds): refused before anything is decoded.
MAX_ARCHIVE_PIXELS = 8 * 1024**3
#: Largest manifest.json read.
MAX_MANIFEST_BYTES = 64 * 1024 * 1024


class ArchiveError(FastvgError):
    """An uploaded zip that is not an ImageFolder archive fastvg can import."""

    kind = "invalid_archive"


class ArchiveImages:
    """The images of an archive, decoded one at a time as they are iterated: (label, frame, member name).

    len() is the number of image members found (before decoding); members that
    fail to decode are skipped and their reasons added to ``refused``. Each
    frame is at most MAX_STORED_SIDE on its long side. Iterate once.
    """

    def __init__(self, zf: zipfile.ZipFile, members: list[tuple[zipfile.ZipInfo, str]], refused: list[str]) -> None:
        self._zf = zf
        self._members = members
        self._refused = refused

    def __len__(self) -> int:
        return len(self._members)

    def __iter__(self) -> Iterator[tuple[str, np.ndarray, str]]:
        try:
            for info, label in self._members:
                try:
                    frame = decode_image(self._zf.read(info), name=info.filename, max_side=MAX_STORED_SIDE)
                except InvalidImageError as exc:
                    self._refused.append(str(exc))
                    continue
                except (
                    zipfile.BadZipFile,
                    OSError,
                    EOFError,
                    RuntimeError,
                    ValueError,
                    NotImplementedError,
                ) as exc:  # damaged, encrypted or oddly compressed members
                    self._refused.append(f"{info.filename}: cannot be read from the zip ({exc})")
                    continue
                yield label, frame, info.filename
                del frame  # not held while the consumer works on the next one
        finally:
            self._zf.close()


@dataclass
class ArchiveContents:
    """The usable images of an archive (decoded as they are iterated), and why the others were refused."""

    images: ArchiveImages
    refused: list[str] = field(default_factory=list)


def export_zip(memory: Memory) -> bytes:
    """The whole memory as zip bytes: ``<label>/<id>.png`` for every example plus ``manifest.json``."""
    with tempfile.TemporaryDirectory(prefix="fastvg-export-") as tmp:
        root = Path(tmp) / "memory"
        memory.export_folder(root)
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
            for path in sorted(root.rglob("*")):
                if path.is_file():
                    zf.write(path, path.relative_to(root).as_posix())
        return buf.getvalue()


def _manifest_labels(zf: zipfile.ZipFile, prefix: str) -> dict[str, str]:
    """file -> label from a manifest.json, when the archive has one (fastvg's own exports do)."""
    name = prefix + "manifest.json"
    try:
        info = zf.getinfo(name)
    except KeyError:
        return {}
    if info.file_size > MAX_MANIFEST_BYTES:
        raise ArchiveError("manifest.json in the zip is too large; remove it or export the memory again.")
    not_manifest = (
        "manifest.json in the zip is not a fastvg manifest; remove it, or zip a folder "
        "with one sub-folder of images per label."
    )
    try:
        data = json.loads(zf.read(info))
        return {str(e["file"]): str(e["label"]) for e in data.get("examples", [])}
    except RecursionError:  # nested thousands deep: no manifest fastvg writes
        raise ArchiveError(f"{not_manifest} (It is nested too deeply to read.)") from None
    except (ValueError, KeyError, TypeError, AttributeError):
        raise ArchiveError(not_manifest) from None


def _header_pixels(zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> int:
    """Pixels a member will decode to, from its header (0 when it has none: decoding will refuse it)."""
    try:
        with zf.open(info) as f, Image.open(f, formats=DECODERS) as img:
            w, h = img.size
    except (
        OSError,
        ValueError,
        SyntaxError,
        EOFError,
        RuntimeError,
        NotImplementedError,
        zipfile.BadZipFile,
        Image.DecompressionBombError,
    ):  # an unreadable header: the member is refused, with why, when decoded
        return 0
    return min(w * h, MAX_PIXELS)  # a larger JPEG is decoded at reduced scale, anything else refused


def read_imagefolder_zip(data: bytes) -> ArchiveContents:
    """The images of an ImageFolder zip (``<label>/<image>``, optionally under one top folder), to be
    decoded as they are iterated (``contents.images``); refusals are listed in ``contents.refused``.

    Raises ArchiveError when the bytes are not a zip, or it is too big when expanded,
    or its images hold too many pixels in all, or it has no label folders with images.
    """
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, ValueError):
        raise ArchiveError(
            "The upload is not a zip file; export a memory with the page's Export button, "
            "or zip a folder with one sub-folder of images per label."
        ) from None
    try:
        contents = _plan(zf)
    except BaseException:
        zf.close()
        raise
    return contents


def _plan(zf: zipfile.ZipFile) -> ArchiveContents:
    infos = [i for i in zf.infolist() if not i.is_dir()]
    if len(infos) > MAX_MEMBERS:
        raise ArchiveError(f"The zip holds {len(infos)} files; the limit is {MAX_MEMBERS}. Split it.")
    if sum(i.file_size for i in infos) > MAX_EXPANDED_BYTES:
        raise ArchiveError(f"The zip expands to more than {MAX_EXPANDED_BYTES // 1024**3} GiB; split it.")
    parts = {i.filename: PurePosixPath(i.filename.replace("\\", "/")).parts for i in infos}
    safe = [p for p in parts.values() if p[:1] != ("/",) and ".." not in p]
    tops = {p[0] for p in safe if len(p) >= 3}
    prefix = ""
    if len(tops) == 1 and all(len(p) >= 2 and p[0] in tops for p in safe):
        prefix = next(iter(tops)) + "/"
    manifest = _manifest_labels(zf, prefix)
    refused: list[str] = []
    members: list[tuple[zipfile.ZipInfo, str]] = []
    folder_of: dict[str, str] = {}  # label -> the folder named so (without a manifest: folder names are labels)
    for info in infos:
        p = parts[info.filename][1:] if prefix else parts[info.filename]
        if p[:1] == ("/",) or ".." in p:
            refused.append(f"{info.filename}: points outside the archive; skipped")
            continue
        if any(s.startswith(".") or s == "__MACOSX" for s in p) or p == ("manifest.json",):
            continue
        if PurePosixPath(p[-1]).suffix.lower() not in IMAGE_SUFFIXES:
            continue
        if len(p) != 2:
            refused.append(f"{info.filename}: not inside a label folder (the layout is <label>/<image>)")
            continue
        if info.file_size > MAX_FILE_BYTES:
            refused.append(f"{info.filename}: larger than {MAX_FILE_BYTES // 2**20} MiB")
            continue
        try:
            label = normalise_label(manifest.get("/".join(p), p[0]))
        except InvalidLabelError as exc:
            refused.append(str(exc))
            continue
        if not manifest and folder_of.setdefault(label, p[0]) != p[0]:
            raise ArchiveError(one_label_twice(folder_of[label], p[0], label, "the zip"))
        members.append((info, label))
    if not members:
        raise ArchiveError(
            "The zip has no label folders with images; the layout is <label>/<image>.png "
            "(what the Export button writes)."
        )
    pixels = 0
    for info, _ in members:
        pixels += _header_pixels(zf, info)
        if pixels > MAX_ARCHIVE_PIXELS:
            raise ArchiveError(
                f"The zip's images hold more than {MAX_ARCHIVE_PIXELS / 1e9:.1f} gigapixels in all; "
                "split it into smaller zips."
            )
    return ArchiveContents(ArchiveImages(zf, members, refused), refused)
