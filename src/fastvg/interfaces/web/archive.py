"""Memory as a zip: the ImageFolder tree plus manifest.json that `fastvg memory export` writes, zipped.

Export writes the tree with the store's export and zips it. Import reads an
uploaded zip entirely in memory: member names are only parsed for their
label folder (validated as a label), never used as paths, so nothing the
client sends touches the file system except through the store.
"""
from __future__ import annotations

import io
import json
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np

from fastvg.errors import FastvgError, InvalidImageError, InvalidLabelError
from fastvg.memory.labels import normalise_label
from fastvg.memory.store import Memory
from fastvg.vision.preprocess import IMAGE_SUFFIXES, MAX_FILE_BYTES, decode_image

#: Most members an imported zip may hold.
MAX_MEMBERS = 20_000
#: Most bytes an imported zip may expand to (a zip bomb is refused before anything is decoded).
MAX_EXPANDED_BYTES = 2 * 1024 ** 3


class ArchiveError(FastvgError):
    """An uploaded zip that is not an ImageFolder archive fastvg can import."""

    kind = "invalid_archive"


@dataclass
class ArchiveContents:
    """The usable images of an archive, and why the others were refused."""

    images: list[tuple[str, np.ndarray, str]] = field(default_factory=list)  # (label, frame, member name)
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
    if info.file_size > 64 * 1024 * 1024:
        raise ArchiveError("manifest.json in the zip is too large; remove it or export the memory again.")
    try:
        data = json.loads(zf.read(info))
        return {str(e["file"]): str(e["label"]) for e in data.get("examples", [])}
    except (ValueError, KeyError, TypeError, AttributeError):
        raise ArchiveError("manifest.json in the zip is not a fastvg manifest; remove it, or zip a folder "
                           "with one sub-folder of images per label.") from None


def read_imagefolder_zip(data: bytes) -> ArchiveContents:
    """Decode every image of an ImageFolder zip (``<label>/<image>``, optionally under one top folder).

    Raises ArchiveError when the bytes are not a zip, or it is too big when expanded,
    or it has no label folders with images.
    """
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, ValueError):
        raise ArchiveError("The upload is not a zip file; export a memory with the page's Export button, "
                           "or zip a folder with one sub-folder of images per label.") from None
    with zf:
        infos = [i for i in zf.infolist() if not i.is_dir()]
        if len(infos) > MAX_MEMBERS:
            raise ArchiveError(f"The zip holds {len(infos)} files; the limit is {MAX_MEMBERS}. Split it.")
        if sum(i.file_size for i in infos) > MAX_EXPANDED_BYTES:
            raise ArchiveError(f"The zip expands to more than {MAX_EXPANDED_BYTES // 1024 ** 3} GiB; split it.")
        parts = {i.filename: PurePosixPath(i.filename.replace("\\", "/")).parts for i in infos}
        safe = [p for p in parts.values() if p[:1] != ("/",) and ".." not in p]
        tops = {p[0] for p in safe if len(p) >= 3}
        prefix = ""
        if len(tops) == 1 and all(len(p) >= 2 and p[0] in tops for p in safe):
            prefix = next(iter(tops)) + "/"
        manifest = _manifest_labels(zf, prefix)
        out = ArchiveContents()
        for info in infos:
            p = parts[info.filename][1:] if prefix else parts[info.filename]
            if p[:1] == ("/",) or ".." in p:
                out.refused.append(f"{info.filename}: points outside the archive; skipped")
                continue
            if any(s.startswith(".") or s == "__MACOSX" for s in p) or p == ("manifest.json",):
                continue
            if PurePosixPath(p[-1]).suffix.lower() not in IMAGE_SUFFIXES:
                continue
            if len(p) != 2:
                out.refused.append(f"{info.filename}: not inside a label folder (the layout is <label>/<image>)")
                continue
            if info.file_size > MAX_FILE_BYTES:
                out.refused.append(f"{info.filename}: larger than {MAX_FILE_BYTES // 2 ** 20} MiB")
                continue
            try:
                label = normalise_label(manifest.get("/".join(p), p[0]))
                frame = decode_image(zf.read(info), name=info.filename)
            except (InvalidImageError, InvalidLabelError) as exc:
                out.refused.append(str(exc))
                continue
            except (zipfile.BadZipFile, OSError, EOFError, RuntimeError) as exc:
                out.refused.append(f"{info.filename}: cannot be read from the zip ({exc})")
                continue
            out.images.append((label, frame, info.filename))
    if not out.images:
        raise ArchiveError("The zip has no label folders with images; the layout is <label>/<image>.png "
                           "(what the Export button writes).")
    return out
