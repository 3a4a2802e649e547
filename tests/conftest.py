"""Shared fixtures: the SOTA data set from ../shared, the real encoder, cached SOTA features.

Data: $FASTVG_SHARED/datasets when FASTVG_SHARED is set (FASTVG_SHARED=/nonexistent runs the suite as
on a fresh clone), else ../shared/datasets beside the repository, else the per-user folder that
`fastvg data get sota` / `fastvg data get omniglot` fill. Every test that needs data skips, with the
reason, when it is absent: use the `sota` fixture or sota_path(), which skip by themselves.
"""

from __future__ import annotations

import os
from pathlib import Path

import fastvg  # noqa: F401  (first: it sets numpy's BLAS threads before numpy loads, as for a user)

# isort: split
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
# features of data sets are cached here between test runs (ignored by git)
os.environ.setdefault("FASTVG_CACHE", str(REPO / ".cache"))
os.environ.setdefault("FASTVG_PROGRESS", "0")
SHARED = Path(os.environ.get("FASTVG_SHARED", REPO.parent / "shared"))
if "FASTVG_SHARED" not in os.environ and not (SHARED / "datasets" / "sota").is_dir():
    # a fresh clone: what `fastvg data get` downloaded, laid out as <folder>/datasets/<name> like ../shared;
    # FASTVG_SHARED tells the benchmarks' helpers and every subprocess the same
    from fastvg.data import DATASETS, default_data_dir

    if DATASETS["sota"].is_complete(default_data_dir() / "sota"):
        SHARED = default_data_dir().parent
        os.environ["FASTVG_SHARED"] = str(SHARED)
SOTA = SHARED / "datasets" / "sota"
OMNIGLOT = SHARED / "datasets" / "omniglot"
#: The reason tests that need SOTA give when they skip.
NO_SOTA = f"SOTA not found at {SOTA}; set FASTVG_SHARED to the shared folder or run `fastvg data get sota`"
SOTA_LABELS = sorted(p.name for p in SOTA.iterdir() if p.is_dir()) if SOTA.is_dir() else []


def sota_path(label: str, i: int) -> Path:
    """Path of SOTA image i of a label, in natural order (SOTA: Cano Santín 2019, CC BY 4.0).

    Usually <label>/<label><i>.png; stuffed_toy's files are named plush<i>.png. Skips the
    calling test when SOTA is absent.
    """
    if not SOTA.is_dir():
        pytest.skip(NO_SOTA)
    path = SOTA / label / f"{label}{i}.png"
    if not path.is_file():
        from fastvg.vision.preprocess import list_images

        return list_images(SOTA / label)[i]
    return path


#: Colour and shape of each generated "object" (generated_path): distinct enough for any encoder.
_GENERATED_LOOKS = {
    "apple": ((200, 30, 30), "disk"),
    "banana": ((230, 210, 40), "bar"),
    "cup": ((40, 90, 200), "square"),
    "pen": ((30, 30, 30), "bar"),
    "laptop": ((120, 120, 130), "square"),
    "desk_lamp": ((20, 160, 60), "disk"),
}
_GENERATED_DIR: Path | None = None


def generated_image(label: str, i: int, size: int = 224) -> np.ndarray:
    """A made-up (size, size, 3) uint8 photo of `label`'s object, view i: a coloured shape on a noisy table.

    Deterministic; views of one label differ in position, size and noise. Tests that need pictures
    but not SOTA's contents use these, so they run on a fresh clone without data.
    """
    import zlib

    rng = np.random.default_rng(zlib.crc32(f"{label}/{i}".encode()))
    colour, shape = _GENERATED_LOOKS.get(label, (tuple(int(c) for c in rng.integers(0, 256, 3)), "disk"))
    img = (np.full((size, size, 3), 180) + rng.normal(0, 5, (size, size, 3))).astype(np.int16)
    yy, xx = np.mgrid[:size, :size]
    cy, cx = size / 2 + rng.uniform(-0.12, 0.12, 2) * size
    r = size * rng.uniform(0.18, 0.26)
    if shape == "disk":
        mask = (yy - cy) ** 2 + (xx - cx) ** 2 < r**2
    elif shape == "bar":
        mask = (abs(yy - cy) < r * 0.3) & (abs(xx - cx) < r * 1.4)
    else:
        mask = (abs(yy - cy) < r) & (abs(xx - cx) < r)
    img[mask] = np.array(colour) + rng.normal(0, 4, (int(mask.sum()), 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def generated_path(label: str, i: int) -> Path:
    """generated_image(label, i) as a PNG file (written once per test session): <dir>/<label>/<label><i>.png."""
    global _GENERATED_DIR
    import atexit
    import shutil
    import tempfile

    from PIL import Image

    if _GENERATED_DIR is None:
        _GENERATED_DIR = Path(tempfile.mkdtemp(prefix="fastvg-generated-"))
        atexit.register(shutil.rmtree, _GENERATED_DIR, True)
    path = _GENERATED_DIR / label / f"{label}{i}.png"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(generated_image(label, i)).save(path)
    return path


def generated_tree(root: Path, labels: dict[str, int]) -> Path:
    """An ImageFolder tree of generated images under root: label -> number of images."""
    for label, n in labels.items():
        (root / label).mkdir(parents=True, exist_ok=True)
        for i in range(n):
            (root / label / f"{label}{i}.png").write_bytes(generated_path(label, i).read_bytes())
    return root


@pytest.fixture(scope="session")
def sota() -> Path:
    if not SOTA.is_dir():
        pytest.skip(NO_SOTA)
    return SOTA


@pytest.fixture(scope="session")
def encoder():
    from fastvg.vision.encoders import load_encoder

    return load_encoder("efficientnet-lite0")


@pytest.fixture(scope="session")
def sota_features(sota, encoder) -> dict[str, np.ndarray]:
    """label -> (20, dim) features of SOTA images 0..19, in numeric order."""
    from fastvg.config import default_cache_dir
    from fastvg.vision.cache import FeatureCache, encode_files

    cache = FeatureCache(default_cache_dir() / "features.sqlite3")
    paths = [sota_path(lbl, i) for lbl in SOTA_LABELS for i in range(20)]
    feats = encode_files(encoder, paths, cache)
    cache.close()
    return {lbl: feats[j * 20 : (j + 1) * 20] for j, lbl in enumerate(SOTA_LABELS)}


@pytest.fixture()
def one_torch_thread():
    """One torch thread while a test runs: on a shared 2-core machine torch's thread pool oversubscribes
    the cores and a head's retrain gets about ten times slower (the web tests use it)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


#: The tiny deterministic encoder (numpy only, about a millisecond a frame) for suites that test plumbing
#: (web, chat, memory, crash, concurrency, ROS) rather than accuracy or speed.
PLUMBING_ENCODER = "colour-histogram"


@pytest.fixture(scope="session")
def plumbing_encoder():
    """The colour-histogram encoder: what tests of the plumbing pass to Agent.open(..., encoder=...)."""
    from fastvg.vision.encoders import load_encoder

    return load_encoder(PLUMBING_ENCODER)


@pytest.fixture()
def plumbing_env(monkeypatch):
    """$FASTVG_ENCODER=colour-histogram for the processes a test starts (fastvg chat, serve, ros).

    A test that asserts recognition inside such a module undoes it: monkeypatch.delenv("FASTVG_ENCODER").
    """
    from fastvg.config import ENCODER_ENV

    monkeypatch.setenv(ENCODER_ENV, PLUMBING_ENCODER)
    return PLUMBING_ENCODER


@pytest.fixture(scope="module")
def plumbing_env_module():
    """plumbing_env for a whole module, for module-scoped fixtures that start processes (a fork server)."""
    from fastvg.config import ENCODER_ENV

    before = os.environ.get(ENCODER_ENV)
    os.environ[ENCODER_ENV] = PLUMBING_ENCODER
    yield PLUMBING_ENCODER
    if before is None:
        os.environ.pop(ENCODER_ENV, None)
    else:
        os.environ[ENCODER_ENV] = before
