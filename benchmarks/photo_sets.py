"""Photo sets that are not SOTA, made from it, to check that the confidence holds on them (issue 13).

    python benchmarks/photo_sets.py OUT [--sota DIR] [--omniglot DIR]

Writes ImageFolder trees under OUT (never into the repository):

- ``sota-cast``: every SOTA image with a warm colour cast and lower contrast (another camera's white balance);
- ``sota-blur``: blurred and darker (a cheap webcam in a dim room);
- ``sota-crop``: a tight off-centre crop, mirrored, resized (another framing, objects larger in the view);
- ``omniglot-eval``: 20 characters of the Omniglot evaluation split (one of its alphabets after another,
  seed 0), each drawn by 20 people, as 105 x 105 images (Lake et al. 2015, MIT licence);
- ``clusters``: generated images whose labels overlap by a known amount (see ``cluster_images``);
- ``table``: every SOTA image shrunk to 25-45% of the frame's side and pasted, edges feathered, at a random
  place on one shared textured background, so most of every frame is the same for every label (a robot's
  view of a table top, see ``table_frame``);
- ``lookalike``: ten SOTA labels and, as ten more labels, mirrored copies of the same images with the hues
  turned by a third of the colour circle ("apple" and "recoloured apple": look-alike products);
- ``omniglot-alphabet``: 20 characters of one Omniglot alphabet (Malayalam), 20 drawers each: labels of one
  script that look alike;
- ``turntable``: one SOTA image per label, seen 15 ways (rotated, zoomed, shifted, lit, mirrored;
  ``turntable_view``), as objects turned in front of a fixed camera;
- ``shelf``: each SOTA image as the middle of a row of three products, cropped so the neighbours'
  edges show (other labels' images, drawn at random): crops of a shelf.

Three more sets owe nothing to SOTA: objects of other kinds, cut out (photos with an alpha channel) by the
Tux Paint project (its stamps, GPL-2.0-or-later, Bill Kendrick and contributors; Debian's
``tuxpaint-stamps-default``, read from ``--stamps``, default /usr/share/tuxpaint/stamps):

- ``stamps-objects``: 20 stamps drawn at random (seed 0) among the photo-like ones, each seen 15 ways
  (``stamp_view``: scaled, turned, placed, lit and mirrored at random on a random background): objects
  the project never chose, shown to a camera;
- ``stamps-kinds``: kinds of things as labels (the stamp folders with at least 8 photo-like stamps, as Tux
  Paint files them: birds, flowers, fruit, ..., up to 12 stamps each), each stamp one view: a label is a
  kind seen as different objects, harder than an object seen again;
- ``stamps-cutouts``: the stamps of stamps-objects, each of 15 views (``stamp_cutout``: scaled, turned,
  lit, mirrored) kept cut out, an RGBA PNG cropped to the object: ``fastvg evaluate-scenes`` stands such
  objects on one shared background, as on a table, with boxes that fit them (the other sets' scenes paste
  whole pictures).

Then, for each: ``fastvg simulate OUT/NAME --objects 20 --turns-per-object 12 --seed 0`` (stamps-kinds:
``--objects 15 --turns-per-object 8``, all it has).
Every set is drawn with a fixed seed, so the same command writes the same images.
SOTA: José Miguel Cano Santín (2019), CC BY 4.0.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from PIL import Image, ImageEnhance, ImageFilter, ImageOps

REPO = Path(__file__).resolve().parents[1]


def default_data() -> Path:
    """$FASTVG_DATA, else the first ``shared/datasets`` beside the checkout or one level up (a worktree)."""
    env = os.environ.get("FASTVG_DATA")
    if env:
        return Path(env)
    for up in (REPO.parent, REPO.parent.parent):
        if (up / "shared" / "datasets").is_dir():
            return up / "shared" / "datasets"
    return REPO.parent / "shared" / "datasets"


def fastvg_on_path() -> None:
    """Let the functions that need fastvg import it from this checkout (once, however often they are called)."""
    src = str(REPO / "src")
    if src not in sys.path:
        sys.path.insert(0, src)


DATA = default_data()
#: Every generated set is drawn from this seed (one set per command, the same images each time).
SEED = 0


def cast(img: Image.Image) -> Image.Image:
    """Warm cast, lower contrast."""
    arr = np.asarray(ImageEnhance.Contrast(img).enhance(0.7), dtype=np.float32)
    arr = arr * np.array([1.12, 1.0, 0.78]) + np.array([12.0, 4.0, 0.0])
    return Image.fromarray(np.clip(arr, 0, 255).astype(np.uint8))


def blur(img: Image.Image) -> Image.Image:
    """Gaussian blur and darker."""
    return ImageEnhance.Brightness(img.filter(ImageFilter.GaussianBlur(radius=3))).enhance(0.65)


def crop(img: Image.Image) -> Image.Image:
    """A 70% crop towards the lower right, mirrored."""
    w, h = img.size
    box = (int(0.22 * w), int(0.2 * h), int(0.92 * w), int(0.9 * h))
    return ImageOps.mirror(img.crop(box)).resize((w, h))


def transformed_sota(sota: Path, out: Path, name: str, fn) -> None:
    for label in sorted(p for p in sota.iterdir() if p.is_dir()):
        dest = out / name / label.name
        dest.mkdir(parents=True, exist_ok=True)
        for f in sorted(label.iterdir()):
            if f.suffix.lower() in (".png", ".jpg", ".jpeg"):
                fn(Image.open(f).convert("RGB")).save(dest / (f.stem + ".png"))


def omniglot_tree(omniglot: Path, out: Path, characters: int = 20, seed: int = 0) -> None:
    fastvg_on_path()
    from fastvg.experiments.omniglot import load_omniglot

    chars = load_omniglot(omniglot, "evaluation", size=105)
    rng = np.random.default_rng(seed)
    for c in sorted(rng.choice(len(chars), size=characters, replace=False)):
        name = chars.names[c].replace("/", " ").replace("_", " ").lower()
        dest = out / "omniglot-eval" / name
        dest.mkdir(parents=True, exist_ok=True)
        for d, img in enumerate(chars.images[c]):
            Image.fromarray(img).convert("RGB").save(dest / f"drawer{d:02d}.png")


def cluster_images(
    out: Path, labels: int = 20, per_label: int = 15, overlap: float = 0.3, seed: int = 0, noise: float = 16.0
) -> None:
    """Images whose labels are noisy versions of random colour patterns; overlap: share of each label's
    pattern taken from one neighbour (0: unrelated labels, 1: pairs of identical labels)."""
    rng = np.random.default_rng(seed)
    bases = rng.integers(0, 256, size=(labels, 8, 8, 3)).astype(np.float32)
    for j in range(labels):
        pattern = (1 - overlap) * bases[j] + overlap * bases[j ^ 1 if (j ^ 1) < labels else j]
        dest = out / "clusters" / f"pattern {j:02d}"
        dest.mkdir(parents=True, exist_ok=True)
        for i in range(per_label):
            noisy = np.clip(pattern + rng.normal(0, noise, size=pattern.shape), 0, 255).astype(np.uint8)
            Image.fromarray(noisy).resize((224, 224), Image.NEAREST).save(dest / f"{i:02d}.png")


def sota_labels(sota: Path) -> list[tuple[str, list[Path]]]:
    """(label, its image files in sorted order) of an ImageFolder tree."""
    out = []
    for label in sorted(p for p in sota.iterdir() if p.is_dir()):
        files = sorted(f for f in label.iterdir() if f.suffix.lower() in (".png", ".jpg", ".jpeg"))
        if files:
            out.append((label.name, files))
    return out


def texture(size: int, rng: np.random.Generator) -> Image.Image:
    """A table top: wood-like grain (bands warped by smooth noise), colour blotches and fine grain noise."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    smooth = np.asarray(
        Image.fromarray(rng.integers(0, 256, size=(6, 6), dtype=np.uint8)).resize((size, size), Image.BICUBIC),
        dtype=np.float32,
    )
    grain = 0.5 + 0.5 * np.sin(2 * np.pi * (14 * yy + 0.02 * smooth + 0.6 * np.sin(3 * xx)))
    base = np.array([150.0, 110.0, 75.0])
    img = base[None, None, :] * (0.75 + 0.35 * grain[..., None]) + 0.25 * (smooth[..., None] - 128.0)
    img += rng.normal(0.0, 7.0, size=img.shape)
    return Image.fromarray(np.clip(img, 0, 255).astype(np.uint8))


def feathered_mask(w: int, h: int, edge: float = 0.18) -> Image.Image:
    """An alpha mask, opaque in the middle, fading to nothing over ``edge`` of each side (an ellipse-ish blob)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    d = np.maximum(np.abs(2 * xx / max(w - 1, 1) - 1), np.abs(2 * yy / max(h - 1, 1) - 1)) ** 2
    d = 0.5 * d + 0.5 * ((2 * xx / max(w - 1, 1) - 1) ** 2 + (2 * yy / max(h - 1, 1) - 1) ** 2)
    alpha = np.clip((1.0 - d) / (2 * edge), 0.0, 1.0)
    return Image.fromarray((255 * alpha).astype(np.uint8))


def table_frame(img: Image.Image, background: Image.Image, rng: np.random.Generator) -> Image.Image:
    """img shrunk to 25-45% of the background's side, pasted (feathered) at a random place on it."""
    size = background.size[0]
    side = int(size * rng.uniform(0.25, 0.45))
    small = img.resize((side, side), Image.BILINEAR)
    x, y = (int(v) for v in rng.integers(0, size - side + 1, size=2))
    frame = background.copy()
    frame.paste(small, (x, y), feathered_mask(side, side))
    return frame


def table_tree(sota: Path, out: Path, seed: int = SEED) -> None:
    rng = np.random.default_rng(seed)
    labels = sota_labels(sota)
    background = texture(Image.open(labels[0][1][0]).size[0], rng)  # frames as large as the photos
    for label, files in labels:
        dest = out / "table" / label
        dest.mkdir(parents=True, exist_ok=True)
        for f in files:
            table_frame(Image.open(f).convert("RGB"), background, rng).save(dest / (f.stem + ".png"))


def recolour(img: Image.Image, turn: float = 1 / 3) -> Image.Image:
    """Hues turned by ``turn`` of the colour circle, mirrored (another product in the same packaging)."""
    hsv = np.asarray(img.convert("HSV")).copy()
    hsv[..., 0] = ((hsv[..., 0].astype(np.int32) + round(256 * turn)) % 256).astype(np.uint8)
    return ImageOps.mirror(Image.fromarray(hsv, "HSV").convert("RGB"))


def lookalike_tree(sota: Path, out: Path, pairs: int = 10, seed: int = SEED) -> None:
    rng = np.random.default_rng(seed)
    labels = sota_labels(sota)
    for i in sorted(rng.choice(len(labels), size=min(pairs, len(labels)), replace=False)):
        label, files = labels[int(i)]
        for name, fn in ((label, lambda im: im), (f"recoloured {label}", recolour)):
            dest = out / "lookalike" / name
            dest.mkdir(parents=True, exist_ok=True)
            for f in files:
                fn(Image.open(f).convert("RGB")).save(dest / (f.stem + ".png"))


def turntable_view(img: Image.Image, rng: np.random.Generator) -> Image.Image:
    """One view of an object on a turntable: turned up to 35 degrees, zoomed 1-1.5x, shifted, lit, mirrored."""
    w, h = img.size
    fill = tuple(int(v) for v in np.asarray(img).reshape(-1, 3)[:: max(1, w)].mean(axis=0))
    view = img.rotate(float(rng.uniform(-35, 35)), resample=Image.BILINEAR, fillcolor=fill)
    zoom = rng.uniform(1.0, 1.5)
    cw, ch = int(w / zoom), int(h / zoom)
    x0 = int(rng.integers(0, w - cw + 1))
    y0 = int(rng.integers(0, h - ch + 1))
    view = view.crop((x0, y0, x0 + cw, y0 + ch)).resize((w, h), Image.BILINEAR)
    view = ImageEnhance.Brightness(view).enhance(float(rng.uniform(0.75, 1.25)))
    return ImageOps.mirror(view) if rng.random() < 0.5 else view


def turntable_tree(sota: Path, out: Path, views: int = 15, seed: int = SEED) -> None:
    rng = np.random.default_rng(seed)
    for label, files in sota_labels(sota):
        dest = out / "turntable" / label
        dest.mkdir(parents=True, exist_ok=True)
        img = Image.open(files[int(rng.integers(len(files)))]).convert("RGB")
        for v in range(views):
            turntable_view(img, rng).save(dest / f"view{v:02d}.png")


def shelf_frame(img: Image.Image, left: Image.Image, right: Image.Image, show: float) -> Image.Image:
    """img between two neighbours, each showing ``show`` of its width, at img's size."""
    w, h = img.size
    row = Image.new("RGB", (3 * w, h))
    for k, im in enumerate((left, img, right)):
        row.paste(im.resize((w, h)), (k * w, 0))
    cut = int(show * w)
    return row.crop((w - cut, 0, 2 * w + cut, h)).resize((w, h), Image.BILINEAR)


def shelf_tree(sota: Path, out: Path, seed: int = SEED) -> None:
    rng = np.random.default_rng(seed)
    labels = sota_labels(sota)
    for j, (label, files) in enumerate(labels):
        dest = out / "shelf" / label
        dest.mkdir(parents=True, exist_ok=True)
        others = [i for i in range(len(labels)) if i != j]
        for f in files:
            a, b = (labels[int(i)][1] for i in rng.choice(others, size=2, replace=False))
            left, right = (Image.open(g[int(rng.integers(len(g)))]).convert("RGB") for g in (a, b))
            frame = shelf_frame(Image.open(f).convert("RGB"), left, right, float(rng.uniform(0.15, 0.3)))
            frame.save(dest / (f.stem + ".png"))


def omniglot_alphabet_tree(
    omniglot: Path, out: Path, alphabet: str = "Malayalam", characters: int = 20, seed: int = SEED
) -> None:
    fastvg_on_path()
    from fastvg.experiments.omniglot import load_omniglot

    chars = load_omniglot(omniglot, "evaluation", size=105)
    mine = [i for i, a in enumerate(chars.alphabets) if a == alphabet]
    rng = np.random.default_rng(seed)
    for c in sorted(rng.choice(mine, size=min(characters, len(mine)), replace=False)):
        name = chars.names[int(c)].replace("/", " ").replace("_", " ").lower()
        dest = out / "omniglot-alphabet" / name
        dest.mkdir(parents=True, exist_ok=True)
        for d, img in enumerate(chars.images[int(c)]):
            Image.fromarray(img).convert("RGB").save(dest / f"drawer{d:02d}.png")


#: Where Debian's tuxpaint-stamps-default puts the Tux Paint stamps.
STAMPS = Path("/usr/share/tuxpaint/stamps")
#: How to get them where that package cannot be installed (one line, printed when they are missing).
STAMPS_HOWTO = (
    "apt-get install tuxpaint-stamps-default, or without root: apt-get download tuxpaint-stamps-default && "
    "dpkg-deb -x tuxpaint-stamps-default_*.deb DIR, then --stamps DIR/usr/share/tuxpaint/stamps"
)
#: Stamp folders left out: letters, signs and shapes (not objects), cartoons, themes that mix kinds.
STAMP_SKIP = ("symbols", "cartoon", "seasonal")
#: Side of the frames the stamps are shown in (SOTA's).
STAMP_FRAME = 224


def photo_stamps(stamps: Path) -> list[Path]:
    """The stamps that are cut-out objects: an alpha channel covering 5-97 % of the image, sides of 48 px or more."""
    out = []
    for f in sorted(stamps.rglob("*.png")):
        rel = f.relative_to(stamps).as_posix()
        if any(part in rel for part in STAMP_SKIP):
            continue
        im = Image.open(f)
        if im.mode not in ("RGBA", "LA", "P") or min(im.size) < 48:
            continue
        cover = float((np.asarray(im.convert("RGBA"))[..., 3] > 128).mean())
        if 0.05 < cover < 0.97:
            out.append(f)
    return out


def stamp_label(path: Path) -> str:
    """A stamp's file name as a label: "european-bear.png" -> "european bear", "7_uranus.png" -> "uranus"."""
    words = path.stem.replace("_", " ").replace("-", " ").lower().split()
    while len(words) > 1 and words[0].isdigit():  # Tux Paint's ordering prefixes
        words = words[1:]
    return " ".join(words)


def stamp_view(stamp: Image.Image, rng: np.random.Generator, side: int = STAMP_FRAME) -> Image.Image:
    """The cut-out stamp on a random background (scenes' kinds or a table top): its longer side 45-85 % of the
    frame, turned up to 20 degrees, at a random place, lit 0.75-1.25, mirrored half the time, with sensor noise."""
    fastvg_on_path()
    from fastvg.experiments.scenes import BACKGROUNDS, background

    kind = int(rng.integers(len(BACKGROUNDS) + 1))
    if kind == len(BACKGROUNDS):
        frame = texture(side, rng)
    else:
        frame = Image.fromarray(background(BACKGROUNDS[kind], (side, side), rng))
    obj = stamp_cutout(stamp, rng, side)
    x = int(rng.integers(0, side - obj.width + 1))
    y = int(rng.integers(0, side - obj.height + 1))
    frame.paste(obj.convert("RGB"), (x, y), obj.getchannel("A"))
    arr = np.asarray(frame, dtype=np.float32) + rng.normal(0, 3, (side, side, 3))
    return Image.fromarray(np.clip(arr, 0, 255).astype(np.uint8))


def stamp_cutout(stamp: Image.Image, rng: np.random.Generator, side: int = STAMP_FRAME) -> Image.Image:
    """The stamp as one view of the object, still cut out (RGBA): mirrored half the time, turned up to 20
    degrees, its longer side 45-85 % of side, lit 0.75-1.25."""
    obj = stamp.convert("RGBA")
    if rng.random() < 0.5:
        obj = ImageOps.mirror(obj)
    obj = obj.rotate(float(rng.uniform(-20, 20)), resample=Image.BICUBIC, expand=True)
    scale = rng.uniform(0.45, 0.85) * side / max(obj.size)
    obj = obj.resize((max(1, round(obj.width * scale)), max(1, round(obj.height * scale))), Image.LANCZOS)
    rgb = ImageEnhance.Brightness(obj.convert("RGB")).enhance(float(rng.uniform(0.75, 1.25)))
    return Image.merge("RGBA", (*rgb.split(), obj.getchannel("A")))


def chosen_stamps(stamps: Path, objects: int, rng: np.random.Generator) -> dict[str, Path]:
    """objects photo-like stamps drawn at random, by label."""
    found = photo_stamps(stamps)
    chosen: dict[str, Path] = {}
    for i in rng.permutation(len(found)):
        chosen.setdefault(stamp_label(found[int(i)]), found[int(i)])  # two stamps of one name would be one label
        if len(chosen) == objects:
            break
    return chosen


def stamps_objects_tree(stamps: Path, out: Path, objects: int = 20, views: int = 15, seed: int = SEED) -> None:
    _stamp_views_tree(stamps, out / "stamps-objects", stamp_view, objects, views, seed)


def stamps_cutouts_tree(stamps: Path, out: Path, objects: int = 20, views: int = 15, seed: int = SEED) -> None:
    """The stamps of stamps-objects (same seed, same stamps), each view still cut out: RGBA PNGs cropped to the
    object, which `fastvg evaluate-scenes` stands on one shared background."""
    _stamp_views_tree(stamps, out / "stamps-cutouts", cropped_cutout, objects, views, seed)


def cropped_cutout(stamp: Image.Image, rng: np.random.Generator) -> Image.Image:
    """One cut-out view of a stamp (:func:`stamp_cutout`), cropped to its opaque part."""
    view = stamp_cutout(stamp, rng)
    return view.crop(view.getchannel("A").getbbox() or (0, 0, *view.size))


def _stamp_views_tree(
    stamps: Path,
    dest: Path,
    make_view: Callable[[Image.Image, np.random.Generator], Image.Image],
    objects: int,
    views: int,
    seed: int,
) -> None:
    """dest/<label>/viewNN.png: views views of each of objects stamps drawn with seed (the same stamps for every
    make_view)."""
    rng = np.random.default_rng(seed)
    for label, f in sorted(chosen_stamps(stamps, objects, rng).items()):
        (dest / label).mkdir(parents=True, exist_ok=True)
        img = Image.open(f)
        for v in range(views):
            make_view(img, rng).save(dest / label / f"view{v:02d}.png")


def stamps_kinds_tree(stamps: Path, out: Path, least: int = 8, most: int = 12, seed: int = SEED) -> None:
    rng = np.random.default_rng(seed)
    kinds: dict[Path, list[Path]] = {}
    for f in photo_stamps(stamps):
        kinds.setdefault(f.parent, []).append(f)
    for folder, files in sorted(kinds.items()):
        if len(files) < least:
            continue
        dest = out / "stamps-kinds" / folder.name.replace("_", " ")
        dest.mkdir(parents=True, exist_ok=True)
        for k in sorted(rng.choice(len(files), size=min(most, len(files)), replace=False)):
            stamp_view(Image.open(files[int(k)]), rng).save(dest / f"{files[int(k)].stem}.png")


#: The sets made from Tux Paint's stamps by one function of the stamps folder and the output folder.
STAMP_SETS = {
    "stamps-objects": stamps_objects_tree,
    "stamps-kinds": stamps_kinds_tree,
    "stamps-cutouts": stamps_cutouts_tree,
}

#: The sets made from SOTA by one function of the SOTA tree and the output folder.
SOTA_SETS = {
    "table": table_tree,
    "lookalike": lookalike_tree,
    "turntable": turntable_tree,
    "shelf": shelf_tree,
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--sota", type=Path, default=DATA / "sota")
    ap.add_argument("--omniglot", type=Path, default=DATA / "omniglot")
    ap.add_argument("--stamps", type=Path, default=STAMPS, help="the Tux Paint stamps folder (%(default)s)")
    ap.add_argument("--only", nargs="*", help="write only these sets (default: every set not yet written)")
    args = ap.parse_args(argv)

    def wanted(name: str) -> bool:
        return name in args.only if args.only else not (args.out / name).exists()

    for name, fn in (("sota-cast", cast), ("sota-blur", blur), ("sota-crop", crop)):
        if wanted(name):
            transformed_sota(args.sota, args.out, name, fn)
    for name, make in SOTA_SETS.items():
        if wanted(name):
            make(args.sota, args.out)
    if wanted("omniglot-eval"):
        omniglot_tree(args.omniglot, args.out)
    if wanted("omniglot-alphabet"):
        omniglot_alphabet_tree(args.omniglot, args.out)
    if wanted("clusters"):
        cluster_images(args.out)
    missing = [name for name in STAMP_SETS if wanted(name) and not args.stamps.is_dir()]
    if missing:  # one line for them all
        print(f"{', '.join(missing)}: no Tux Paint stamps at {args.stamps}; {STAMPS_HOWTO}", file=sys.stderr)
    for name, make_stamps in STAMP_SETS.items():
        if wanted(name) and name not in missing:
            make_stamps(args.stamps, args.out)
    print(f"photo sets written under {args.out}" + (f" (not {', '.join(missing)})" if missing else ""))
    return 1 if missing and args.only else 0  # a set asked for by name and not written is a failure


if __name__ == "__main__":
    raise SystemExit(main())
