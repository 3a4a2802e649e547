"""Photo sets that are not SOTA, made from it, to check that the confidence holds on them (issue 13).

    python benchmarks/photo_sets.py OUT [--sota DIR] [--omniglot DIR]

Writes ImageFolder trees under OUT (never into the repository):

- ``sota-cast``: every SOTA image with a warm colour cast and lower contrast (another camera's white balance);
- ``sota-blur``: blurred and darker (a cheap webcam in a dim room);
- ``sota-crop``: a tight off-centre crop, mirrored, resized (another framing, objects larger in the view);
- ``omniglot-eval``: 20 characters of the Omniglot evaluation split (one of its alphabets after another,
  seed 0), each drawn by 20 people, as 105 x 105 images (Lake et al. 2015, MIT licence);
- ``clusters``: generated images whose labels overlap by a known amount (see ``cluster_images``).

Then, for each: ``fastvg simulate OUT/NAME --objects 20 --turns-per-object 12 --seed 0``.
SOTA: José Miguel Cano Santín (2019), CC BY 4.0.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageEnhance, ImageFilter, ImageOps

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("FASTVG_DATA", REPO.parent / "shared" / "datasets"))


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
    sys.path.insert(0, str(REPO / "src"))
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--sota", type=Path, default=DATA / "sota")
    ap.add_argument("--omniglot", type=Path, default=DATA / "omniglot")
    args = ap.parse_args(argv)
    for name, fn in (("sota-cast", cast), ("sota-blur", blur), ("sota-crop", crop)):
        transformed_sota(args.sota, args.out, name, fn)
    omniglot_tree(args.omniglot, args.out)
    cluster_images(args.out)
    print(f"photo sets written under {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
