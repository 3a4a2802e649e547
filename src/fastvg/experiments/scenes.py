"""Composed scenes with known boxes, and `fastvg evaluate-scenes`: how well the agent grounds words in them.

    from fastvg.experiments.scenes import evaluate_scenes
    report = evaluate_scenes("../shared/datasets/sota", objects=(2, 3, 4), scenes=50, seed=0)
    report.rows[0].centre_in_box, report.as_dict()

A scene is a 640 x 480 frame on a plain or textured background (a random
colour; smooth noise, stripes or a checkerboard of two random colours) with 2
to 4 object images of distinct labels pasted whole at random, non-overlapping
positions, each scaled so its longer side is 18 % to 34 % of the frame's width
(:data:`SCALE`), aspect kept, at least :data:`GAP` pixels apart. The
true box of an object is where its image was pasted. An image with transparent
pixels is a *cut-out* (a PNG of an object alone): it is blended onto the scene
by its alpha, so the objects stand on one shared background as on a table, and
its true box is that of its opaque pixels; it is taught, and recognised alone,
in a frame that shows it alone on a background (:func:`alone`).

Each label is taught from its first ``shots`` images (natural order), which
never appear in a scene; scenes draw from the others. Reported per number of
objects: localisation (``locate(frame, label)``'s best box has its centre in
the true box; its IoU >= 0.5), ``detect`` precision and recall (a detection is
right when it names an object of the scene and its centre lies in that
object's box, each object matched once), the share of objects for which the
class-agnostic proposals hold a box with IoU >= 0.5, and the share whose
crop at the true box the agent names right in a naming tier (at least
"unsure"): what verification can at best keep, the accuracy of "What is this?" at a
random point inside each object (its central half: named right in a naming tier) beside the
single-object accuracy (the same images recognised alone, whole: the top label, whatever its
confidence) and *single answered* (the same images asked "What is this?" alone, named right in a
naming tier: the pointed question's own rule, without the scene) and the share of those
single images that "What is this?" without a point answers as a whole frame
with the same label (grounding leaves them as they were), and the left / right
answers ("What is left of the X?") scored whenever both objects are found (the
X located, and its true neighbour named right among the regions the answer
reads: what detect finds): *nearest* when the answer names the true nearest neighbour on that side
(the agent's own rule, :func:`fastvg.grounding.relations.neighbour`, on the true boxes: the closest
of the objects more beside the X than above or below it), *true* when its sentence is true of the scene
(the object named lies on that side, nearest or not: two objects stacked one above the other can both be
left of a third), and the *false locate* rate: ``locate(frame, label)`` for every taught label
that is not in the scene, the share that found it anyway (what "Where is the
X?" answers with a place that holds no X).
"""

from __future__ import annotations

import tempfile
import time
import zlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from fastvg.config import DEFAULT_ENCODER
from fastvg.errors import DatasetError, InvalidImageError
from fastvg.grounding.relations import beside, neighbour
from fastvg.grounding.types import Box, Detection, contains, iou
from fastvg.memory.labels import normalise_label
from fastvg.progress import progress
from fastvg.vision.encoders import Encoder
from fastvg.vision.preprocess import decode_cutout, decode_image, read_file

#: Size of a composed scene (width, height): a webcam frame.
SCENE_SIZE = (640, 480)
#: Range of an object's longer side, as a share of the scene's width.
SCALE = (0.18, 0.34)
#: Smallest gap between two pasted objects, in pixels.
GAP = 6
#: Range of a cut-out's longer side in a frame that shows it alone (taught, or recognised alone), as a share
#: of the width: an object held up to the camera.
ALONE_SCALE = (0.4, 0.65)
#: Opacity from which a cut-out's pixel is part of the object (its true box).
OPAQUE = 128
BACKGROUNDS = ("plain", "noise", "stripes", "checker")


@dataclass(frozen=True)
class SceneObject:
    """One pasted object image: its label, where it was pasted, and the source file."""

    label: str
    box: Box
    path: str


@dataclass
class Scene:
    """A composed frame (RGB uint8) and the objects in it."""

    image: np.ndarray
    objects: list[SceneObject]
    background: str


def _colour(rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, 256, 3).astype(np.float32)


def background(kind: str, size: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A width x height RGB background: plain, smooth noise, stripes or a checkerboard of random colours."""
    w, h = size
    a, b = _colour(rng), _colour(rng)
    if kind == "plain":
        t = np.zeros((h, w), dtype=np.float32)
    elif kind == "noise":
        cell = int(rng.integers(8, 40))
        small = rng.random((h // cell + 2, w // cell + 2)).astype(np.float32)
        big = cv2.resize(small, (w + 2 * cell, h + 2 * cell), interpolation=cv2.INTER_CUBIC)
        t = np.clip(big[cell : cell + h, cell : cell + w], 0, 1).astype(np.float32)
    elif kind == "stripes":
        period = int(rng.integers(10, 60))
        angle = float(rng.uniform(0, np.pi))
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        t = ((np.cos(angle) * xx + np.sin(angle) * yy) % period < period / 2).astype(np.float32)
    elif kind == "checker":
        cell = int(rng.integers(12, 60))
        yy, xx = np.mgrid[0:h, 0:w]
        t = (((xx // cell) + (yy // cell)) % 2).astype(np.float32)
    else:
        raise ValueError(f"unknown background {kind!r}; one of {BACKGROUNDS}")
    img = a[None, None, :] * (1 - t[:, :, None]) + b[None, None, :] * t[:, :, None]
    img += rng.normal(0, 3, img.shape).astype(np.float32)  # sensor noise: no background is perfectly flat
    return np.clip(img, 0, 255).astype(np.uint8)


def _place(
    sizes: Sequence[tuple[int, int]], frame: tuple[int, int], rng: np.random.Generator, tries: int = 200
) -> list[Box] | None:
    w, h = frame
    boxes: list[Box] = []
    for bw, bh in sizes:
        for _ in range(tries):
            x0, y0 = int(rng.integers(0, w - bw + 1)), int(rng.integers(0, h - bh + 1))
            box = (x0, y0, x0 + bw, y0 + bh)
            if all(
                box[0] >= o[2] + GAP or o[0] >= box[2] + GAP or box[1] >= o[3] + GAP or o[1] >= box[3] + GAP
                for o in boxes
            ):
                boxes.append(box)
                break
        else:
            return None
    return boxes


def compose_scene(
    items: Sequence[tuple[str, np.ndarray, str]],
    rng: np.random.Generator,
    size: tuple[int, int] = SCENE_SIZE,
    kind: str | None = None,
    scale: tuple[float, float] = SCALE,
) -> Scene:
    """Paste (label, image, path) items on a background at random non-overlapping places and scales.

    An RGB image is pasted whole and its box is where it lies; an RGBA image (a cut-out,
    :func:`fastvg.vision.preprocess.load_cutout`) is blended by its alpha, so the object stands on the
    scene's background, and its box is that of its opaque pixels.
    """
    w, h = size
    kind = kind or BACKGROUNDS[int(rng.integers(len(BACKGROUNDS)))]
    for _ in range(50):
        sizes = []
        for _, img, _ in items:
            side = rng.uniform(*scale) * w
            ih, iw = img.shape[:2]
            f = side / max(ih, iw)
            sizes.append((max(16, int(iw * f)), max(16, int(ih * f))))
        boxes = _place(sizes, size, rng)
        if boxes is not None:
            break
    else:
        raise DatasetError(f"Cannot place {len(items)} objects without overlap in a {w} x {h} scene.")
    canvas = background(kind, size, rng)
    objects = []
    for (label, img, path), box in zip(items, boxes):
        objects.append(SceneObject(label, _paste(canvas, img, box), path))
    return Scene(canvas, objects, kind)


def _paste(canvas: np.ndarray, img: np.ndarray, box: Box) -> Box:
    """Paste img resized to box (RGBA: blended by its alpha); the box of what was pasted, in canvas pixels."""
    x0, y0, x1, y1 = box
    pasted = cv2.resize(img, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    if pasted.shape[2] == 3:
        canvas[y0:y1, x0:x1] = pasted
        return box
    alpha = pasted[..., 3:].astype(np.float32) / 255.0
    under = canvas[y0:y1, x0:x1].astype(np.float32)
    canvas[y0:y1, x0:x1] = np.clip(under * (1 - alpha) + pasted[..., :3] * alpha + 0.5, 0, 255).astype(np.uint8)
    solid = pasted[..., 3] >= OPAQUE
    rows, cols = np.flatnonzero(solid.any(axis=1)), np.flatnonzero(solid.any(axis=0))
    if not rows.size:
        return box
    return (x0 + int(cols[0]), y0 + int(rows[0]), x0 + int(cols[-1]) + 1, y0 + int(rows[-1]) + 1)


def alone(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The frame an object image is seen in alone: an RGB image as it is; a cut-out pasted on a background of
    the scenes' kinds at :data:`ALONE_SCALE` (what a camera shows when the object is held up to it)."""
    if img.shape[2] == 3:
        return img
    return compose_scene([("", img, "")], rng, scale=ALONE_SCALE).image


# ---------------------------------------------------------------- evaluation


@dataclass
class SceneFigures:
    """Figures of the scenes with one number of objects (see the module docstring); shares in [0, 1]."""

    objects: int
    scenes: int
    proposal_recall: float
    true_box_named: float
    centre_in_box: float
    iou_50: float
    detect_precision: float
    detect_recall: float
    pointed_accuracy: float
    single_accuracy: float
    single_unchanged: float
    left_right: float | None
    left_right_asked: int
    detect_ms: float
    false_locate: float = 0.0
    false_locate_asked: int = 0
    single_answered: float = 0.0
    #: "The Y is left of the X." true of the scene (Y on that side of X: relations.beside), Y the nearest or not
    left_right_true: float | None = None
    #: the pointed answers by the tier they were worded in: tier -> [said, named right]
    pointed_tiers: dict[str, list[int]] = field(default_factory=dict)


@dataclass
class SceneReport:
    """Per number of objects, the figures; with what was taught and how."""

    dataset: str
    labels: int
    shots: int
    seed: int
    encoder: str
    head: str
    rows: list[SceneFigures] = field(default_factory=list)
    #: (file, reason) of the images left out because they could not be read
    unusable: list[tuple[Path, str]] = field(default_factory=list)
    #: (label folder, reason) of the labels in no scene: too few images, or none readable besides the taught
    labels_left_out: list[tuple[str, str]] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        out = asdict(self)
        out["unusable"] = [[str(path), reason] for path, reason in self.unusable]
        return out


def _matches(found: Sequence[Detection], objects: Sequence[SceneObject]) -> int:
    """Detections that name an object of the scene with their centre in its box, each object used once."""
    used: set[int] = set()
    right = 0
    for d in found:
        cx, cy = d.centre
        for i, o in enumerate(objects):
            if i not in used and o.label == d.label and contains(o.box, cx, cy):
                used.add(i)
                right += 1
                break
    return right


def _as_detection(o: SceneObject) -> Detection:
    return Detection(o.label, 1.0, o.box)


def _truth_neighbour(objects: Sequence[SceneObject], anchor: SceneObject, side: str) -> SceneObject | None:
    """The object the agent's rule (:func:`fastvg.grounding.relations.neighbour`) names on that side, read on
    the true boxes."""
    others = [o for o in objects if o is not anchor]
    found = neighbour(_as_detection(anchor), [_as_detection(o) for o in others], side)
    return None if found is None else next(o for o in others if o.box == found.box)


def _on_side(objects: Sequence[SceneObject], anchor: SceneObject, side: str, label: str | None) -> bool:
    """Whether an object of the scene other than the anchor has this label and lies on that side of the
    anchor (:func:`fastvg.grounding.relations.beside`, true boxes): what makes "The Y is left of the X."
    true, nearest or not."""
    centre = _as_detection(anchor).centre
    return any(o is not anchor and o.label == label and beside(centre, _as_detection(o).centre, side) for o in objects)


def load_object(path: Path, unusable: list[tuple[Path, str]]) -> np.ndarray | None:
    """An object image of a data set: RGB (as load_image reads it), or RGBA for a cut-out (it has transparent
    pixels); None (and (path, reason) appended to unusable) when it cannot be read. The file is read once."""
    try:
        data = read_file(path)
        cutout = decode_cutout(data, name=str(path))
        return cutout if cutout is not None else decode_image(data, name=str(path))
    except InvalidImageError as exc:
        unusable.append((path, str(exc)))
        return None


def teach_first_shots(
    agent,
    paths: dict[str, list[Path]],
    shots: int,
    unusable: list[tuple[Path, str]] | None = None,
    rng: np.random.Generator | None = None,
) -> dict[str, list[Path]]:
    """Teach each label its first shots readable images (a damaged file is left out, and listed in unusable).

    A cut-out is taught as a frame that shows it alone (:func:`alone`; rng draws its background and
    place). Returns each label's images after the taught ones, the pool scenes are drawn from; a label
    with no image left after its shots is not in it.
    """
    skipped: list[tuple[Path, str]] = [] if unusable is None else unusable
    rng = rng if rng is not None else np.random.default_rng(0)
    pool: dict[str, list[Path]] = {}
    for lbl, ps in progress(sorted(paths.items()), total=len(paths), desc="teaching", unit="label"):
        taught = 0
        for i, p in enumerate(ps):
            if taught == shots:
                pool[lbl] = ps[i:]
                break
            frame = load_object(p, skipped)
            if frame is not None:
                agent.learn(lbl, alone(frame, rng))
                taught += 1
    return pool


def draw_scene(
    pool: dict[str, list[Path]],
    names: dict[str, str],
    n: int,
    rng: np.random.Generator,
    unusable: list[tuple[Path, str]] | None = None,
) -> tuple[Scene, list[tuple[str, np.ndarray, str]]]:
    """A scene of n distinct labels of the pool, each one of its images drawn at random, and its items.

    names: each pool label as the scene calls it. A file that cannot be read leaves the pool (listed in
    unusable) and another image of the label is drawn. An item's image is RGBA for a cut-out.
    """
    skipped: list[tuple[Path, str]] = [] if unusable is None else unusable
    while True:
        labels = sorted(pool)
        if len(labels) < n:
            raise DatasetError(
                f"only {len(labels)} labels have a readable image left for scenes besides the ones taught; use "
                f"--objects up to {len(labels)}, a smaller --shots, or more images a label."
            )
        items = []
        for c in rng.choice(len(labels), size=n, replace=False):
            lbl = labels[int(c)]
            frame = None
            while frame is None and pool[lbl]:
                p = pool[lbl][int(rng.integers(len(pool[lbl])))]
                frame = load_object(p, skipped)
                if frame is None:
                    pool[lbl].remove(p)
            if frame is None:
                del pool[lbl]  # none of its images left can be read: it leaves the scenes, the draw starts again
                break
            items.append((names[lbl], frame, str(p)))
        else:
            return compose_scene(items, rng), items


def central_point(box: Sequence[float], rng: np.random.Generator) -> tuple[float, float]:
    """A random point of the box's central half (a quarter of its width and height in from each side)."""
    x0, y0, x1, y1 = box
    return (
        rng.uniform(x0 + (x1 - x0) / 4, x1 - (x1 - x0) / 4),
        rng.uniform(y0 + (y1 - y0) / 4, y1 - (y1 - y0) / 4),
    )


def evaluate_scenes(
    dataset: str | Path,
    objects: Sequence[int] = (2, 3, 4),
    scenes: int = 50,
    shots: int = 5,
    seed: int = 0,
    encoder: str | Encoder = DEFAULT_ENCODER,
    head: str = "prototype",
) -> SceneReport:
    """Teach every label of an ImageFolder tree from its first shots images, then measure grounding on scenes.

    encoder: a registered name, or an Encoder object (tests).
    """
    from fastvg.agent import Agent
    from fastvg.config import Settings
    from fastvg.experiments.datasets import imagefolder_paths

    every = imagefolder_paths(dataset)
    paths = {lbl: ps for lbl, ps in every.items() if len(ps) > shots}
    unusable: list[tuple[Path, str]] = []
    if len(paths) < max(objects):
        raise DatasetError(_too_few_labels(dataset, max(objects), shots, len(paths), "images"))
    rng = np.random.default_rng(seed)
    name = encoder if isinstance(encoder, str) else encoder.name
    settings = Settings(encoder=name, head=head, seed=seed)
    report = SceneReport(str(dataset), len(paths), shots, seed, name, head, unusable=unusable)
    report.labels_left_out = [
        (lbl, f"{len(ps)} image(s): --shots {shots} are taught and a scene needs one more")
        for lbl, ps in every.items()
        if len(ps) <= shots
    ]
    with (
        tempfile.TemporaryDirectory(prefix="fastvg-scenes-") as tmp,
        Agent.open(Path(tmp) / "memory", settings, encoder=None if isinstance(encoder, str) else encoder) as agent,
    ):
        pool = teach_first_shots(agent, paths, shots, unusable, np.random.default_rng([seed, 1]))
        # the first look at a frame fits the memory's region model (views of its examples): not a detect's time
        agent.detect(np.full((SCENE_SIZE[1], SCENE_SIZE[0], 3), 128, dtype=np.uint8))
        if len(pool) < max(objects):
            raise DatasetError(_too_few_labels(dataset, max(objects), shots, len(pool), "readable images"))
        names = {lbl: normalise_label(lbl) for lbl in pool}
        single_cache: dict[str, tuple[bool, bool, bool]] = {}
        for n in objects:
            report.rows.append(_evaluate_n(agent, pool, names, n, scenes, rng, single_cache, unusable))
    report.labels_left_out += [
        (lbl, f"no readable image besides the {shots} taught (--shots)") for lbl in paths if lbl not in pool
    ]
    return report


def _too_few_labels(dataset: str | Path, objects: int, shots: int, have: int, what: str) -> str:
    """The refusal of a tree with fewer usable labels than a scene's objects, with what to change."""
    fixes = [f"--objects up to {have}"] if have >= 1 else []
    fixes += [f"a smaller --shots than {shots}"] if shots > 1 else []
    return (
        f"{dataset} needs at least {objects} labels with more than {shots} {what} each (--shots {shots} are taught, "
        f"a scene shows one more); it has {have}. Use {' or '.join([*fixes, 'more images a label'])}."
    )


def _evaluate_n(
    agent,
    pool: dict[str, list[Path]],
    names: dict[str, str],
    n: int,
    scenes: int,
    rng: np.random.Generator,
    single_cache: dict[str, tuple[bool, bool, bool]],
    unusable: list[tuple[Path, str]],
) -> SceneFigures:
    from fastvg.experiments.simulate import named_label
    from fastvg.grounding.proposals import propose

    labels = sorted(pool)

    located = in_box = iou_ok = proposed = true_named = 0
    det_total = det_right = obj_total = obj_found = 0
    pointed_ok = single_ok = single_answered = pointed_n = unchanged = 0
    lr_ok = lr_true = lr_n = 0
    pointed_tiers: dict[str, list[int]] = {}
    false_found = false_asked = 0
    detect_s = 0.0
    for _ in progress(range(scenes), total=scenes, desc=f"{n}-object scenes", unit="scene"):
        scene, items = draw_scene(pool, names, n, rng, unusable)
        t0 = time.perf_counter()
        found = agent.detect(scene.image)
        detect_s += time.perf_counter() - t0
        det_total += len(found)
        right = _matches(found, scene.objects)
        det_right += right
        obj_total += n
        obj_found += right
        boxes = propose(scene.image)
        proposed += sum(max((iou(b, o.box) for b in boxes), default=0.0) >= 0.5 for o in scene.objects)
        seen_ok: dict[str, bool] = {}
        for o, (_, img, path) in zip(scene.objects, items):
            true_named += agent.region_named(scene.image, o.box) == o.label
            best = agent.locate(scene.image, o.label)[:1]
            located += 1
            ok = bool(best) and contains(o.box, *best[0].centre)
            seen_ok[o.label] = ok
            in_box += ok
            iou_ok += bool(best) and iou(best[0].box, o.box) >= 0.5
            reply = agent.respond("What is this?", scene.image, point=central_point(o.box, rng))
            right = named_label(agent, reply) == o.label
            pointed_ok += right
            tally = pointed_tiers.setdefault(agent.state.tier or "unknown", [0, 0])
            tally[0] += 1
            tally[1] += right
            pointed_n += 1
            if path not in single_cache:
                shown = alone(img, np.random.default_rng(zlib.crc32(path.encode())))  # one view a file, every run
                top = agent.recognise(shown, top=1)
                asked = agent.respond("What is this?", shown)  # no point: the frame is answered as a whole
                single_cache[path] = (
                    bool(top) and top[0].label == o.label,
                    asked.box is None and bool(top) and asked.label == top[0].label,
                    named_label(agent, asked) == o.label,
                )
            single_ok += single_cache[path][0]
            unchanged += single_cache[path][1]
            single_answered += single_cache[path][2]
        present = {o.label for o in scene.objects}
        for lbl in labels:
            if names[lbl] not in present:
                false_asked += 1
                false_found += bool(agent.locate(scene.image, names[lbl]))
        for o in scene.objects:
            for side in ("left", "right"):
                truth = _truth_neighbour(scene.objects, o, side)
                if truth is None or not seen_ok[o.label]:
                    continue
                reply = agent.respond(f"What is {side} of the {o.label}?", scene.image)
                # scored when both are found: the X located, its neighbour named right among what the answer read
                if not any(d.label == truth.label and contains(truth.box, *d.centre) for d in reply.detections[1:]):
                    continue
                lr_n += 1
                lr_ok += reply.label == truth.label
                lr_true += _on_side(scene.objects, o, side, reply.label)
    agent.state = type(agent.state)()  # the pointed questions leave the dialogue awaiting a confirmation
    k = max(located, 1)
    return SceneFigures(
        n,
        scenes,
        proposed / k,
        true_named / k,
        in_box / k,
        iou_ok / k,
        det_right / max(det_total, 1),
        obj_found / max(obj_total, 1),
        pointed_ok / max(pointed_n, 1),
        single_ok / max(pointed_n, 1),
        unchanged / max(pointed_n, 1),
        lr_ok / lr_n if lr_n else None,
        lr_n,
        1000.0 * detect_s / max(scenes, 1),
        false_found / max(false_asked, 1),
        false_asked,
        single_answered / max(pointed_n, 1),
        lr_true / lr_n if lr_n else None,
        pointed_tiers,
    )
