"""`fastvg simulate`: a simulated tutor teaches the real Agent, as a new user would, and the turns are scored.

    from fastvg.experiments.simulate import simulate
    res = simulate("../shared/datasets/sota", objects=20, turns_per_object=12, seed=0)
    res.named_right, res.sure_precision, res.novel_named_sure, res.as_dict()

Protocol (issue 13): ``objects`` labels of the tree, each with
``turns_per_object`` distinct images, nothing taught up front, a fresh
temporary memory. Objects arrive one at a time in random order; a new
object's first sighting is unannounced; after it, ``turns_per_object - 1``
review sightings are drawn among the objects met so far, each with a chance
proportional to the sightings it has left; the sightings still left once
every object has arrived come last, shuffled. Every turn shows a frame not
shown before and asks "What is this?". The tutor answers as a person would:
"yes" when the object was named right (in any tier), "no" and then its name
when it was named wrong, its name after "I don't know".

Figures: named_right (% of turns named right in any tier); sure_precision and
sure_share (% of "This is" answers that were right; % of turns answered "This
is"); novel_named_sure (% of first sightings, with at least two other labels
learned, answered "This is") and novel_admitted (% of those answered "I am not
sure" or "I don't know"); tutor_words_per_turn (words of the tutor's answers,
"What is this?" not counted); ms_per_turn (the agent's time per turn,
encoding the frame included).

The session's frames are encoded before it starts, in batches through the
data-set feature cache (``features.sqlite3`` of FASTVG_CACHE), so a rerun on
the same tree does not encode them again; the agent gets them from there by
image hash. The figures are those of encoding each frame as it comes (the
same encoder); ms_per_turn adds encode_ms, the time to encode one frame alone,
measured on a few of the session's frames. view_turns: how many turns the
memory recognised in each view it chose (fastvg.fewshot.views: the whole
frame, the central object, or both); object views are encoded as the session
goes, inside the turns' time.
"""

from __future__ import annotations

import tempfile
import time
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fastvg.config import Settings, default_cache_dir
from fastvg.dialogue.intents import parse
from fastvg.dialogue.policy import with_article
from fastvg.errors import DatasetError
from fastvg.memory.imagefolder import scan_imagefolder
from fastvg.memory.labels import normalise_label, spoken_label
from fastvg.vision.cache import FeatureCache, encode_frames
from fastvg.vision.encoders import Encoder, load_encoder
from fastvg.vision.preprocess import image_hash, load_image

if TYPE_CHECKING:
    from fastvg.agent import Agent, Reply

ASK = "What is this?"
#: Tiers in which the agent names a label ("I don't know" names none).
NAMING = ("sure", "likely", "unsure")


def named_label(agent: Agent, reply: Reply) -> str | None:
    """The label an answer to "What is this?" names in a naming tier (at least "unsure"), or None ("I don't know")."""
    return reply.label if (agent.state.tier or "unknown") in NAMING else None


@dataclass(frozen=True)
class Turn:
    """One sighting: the object shown, whether it was its first, what the agent answered and the tutor said."""

    object: str
    first: bool
    tier: str
    named: str | None
    right: bool
    tutor: tuple[str, ...]
    others_learned: int
    ms: float
    view: str = "frame"  # the view the memory recognised the frame in (fastvg.fewshot.views)


@dataclass(frozen=True)
class SimulationResult:
    """The figures of one simulated session (see the module docstring); percentages in [0, 100]."""

    dataset: str
    objects: int
    turns_per_object: int
    seed: int
    encoder: str
    head: str
    named_right: float
    sure_precision: float | None
    sure_share: float
    novel_named_sure: float | None
    novel_admitted: float | None
    tutor_words_per_turn: float
    ms_per_turn: float
    novel_turns: int = 0
    encode_ms: float = 0.0
    #: turns recognised in each view the memory chose (fastvg.fewshot.views), e.g. {"frame": 40, "both": 200}
    view_turns: dict[str, int] = field(default_factory=dict)
    turns: list[Turn] = field(default_factory=list, repr=False)

    def as_dict(self, with_turns: bool = False) -> dict[str, object]:
        """JSON-ready form (the turns only when asked for)."""
        out = asdict(self)
        if not with_turns:
            out.pop("turns")
        return out


def schedule(objects: Sequence[str], turns_per_object: int, rng: np.random.Generator) -> list[tuple[str, int]]:
    """The order of the sightings: (object, its sighting number), as the protocol says."""
    order = [objects[i] for i in rng.permutation(len(objects))]
    left: dict[str, int] = {}
    shown: dict[str, int] = {}
    turns: list[tuple[str, int]] = []

    def sight(obj: str) -> None:
        turns.append((obj, shown[obj]))
        shown[obj] += 1
        left[obj] -= 1

    for obj in order:
        left[obj], shown[obj] = turns_per_object, 0
        sight(obj)
        for _ in range(turns_per_object - 1):
            met = [o for o in left if left[o] > 0]
            if not met:
                break
            weights = np.array([left[o] for o in met], dtype=np.float64)
            sight(met[int(rng.choice(len(met), p=weights / weights.sum()))])
    rest = [o for o in left for _ in range(left[o])]
    for i in rng.permutation(len(rest)):
        sight(rest[int(i)])
    return turns


def tutor_name(label: str) -> str:
    """How the tutor says a name: the bare name when it is understood as one, else "This is a/an X."."""
    spoken = spoken_label(label)
    intent = parse(spoken)
    if intent.kind == "name" and intent.label is not None and normalise_label(intent.label) == label:
        return spoken
    return f"This is {with_article(label)}."


class PrefetchedEncoder:
    """An encoder that answers from features computed before the session (by image hash), else encodes."""

    def __init__(self, base: Encoder, features: Mapping[str, np.ndarray]) -> None:
        self.base, self.features = base, dict(features)
        self.name, self.dim = base.name, base.dim

    def encode(self, images: Sequence[np.ndarray]) -> np.ndarray:
        hashes = [image_hash(np.asarray(img)) for img in images]
        if all(h in self.features for h in hashes):
            return np.stack([self.features[h] for h in hashes]).astype(np.float32, copy=False)
        return self.base.encode(images)


def prefetch(encoder: Encoder, frames: Sequence[np.ndarray], timed: int = 3) -> tuple[PrefetchedEncoder, float]:
    """The encoder with every frame's features at hand (cached data-set features, else encoded in batches),
    and the milliseconds to encode one frame alone (the mean of ``timed`` frames, after one to warm up)."""
    hashes = [image_hash(f) for f in frames]
    cache = FeatureCache(default_cache_dir() / "features.sqlite3")
    try:
        feats = encode_frames(encoder, frames, cache, hashes, desc="encoding the session's frames")
    finally:
        cache.close()
    sample = list(frames[: timed + 1])
    ms = 0.0
    if sample:
        encoder.encode(sample[:1])
        t0 = time.perf_counter()
        for f in sample[1:] or sample:
            encoder.encode([f])
        ms = 1000.0 * (time.perf_counter() - t0) / max(1, len(sample) - 1)
    return PrefetchedEncoder(encoder, dict(zip(hashes, feats))), ms


def too_few_objects(root: Path, counts: Sequence[int], objects: int, turns_per_object: int) -> str:
    """The one-line refusal of a session the tree cannot give: how many objects it has with enough images,
    and the largest --objects (or --turns-per-object) it can give."""
    big = sum(1 for n in counts if n >= turns_per_object)
    most = sorted(counts, reverse=True)
    turns = most[objects - 1] if objects <= len(most) else None
    fixes = [f"--objects {big}"] if big else []
    if turns is not None:
        fixes.append(f"--turns-per-object {turns}")
    if not fixes:
        fixes.append(f"--objects {len(most)} --turns-per-object {most[-1]}")
    return (
        f"--objects {objects} x --turns-per-object {turns_per_object} needs {objects} labels with at least "
        f"{turns_per_object} images each; {root} has {big} (of {len(counts)}): use {' or '.join(fixes)} (or fewer)."
    )


def choose_frames(
    root: str | Path,
    objects: int,
    turns_per_object: int,
    rng: np.random.Generator,
    unusable: list[tuple[Path, str]] | None = None,
    left_out: list[tuple[str, str]] | None = None,
) -> dict[str, list[Path]]:
    """objects labels of an ImageFolder tree (sorted, then drawn), each with turns_per_object distinct images.

    The tree is read by scan_imagefolder (what it leaves out goes to left_out). Only images that can be
    read are chosen: a damaged file drawn is replaced by the next of the label's other images in a random
    order, and (file, reason) goes to unusable.
    """
    from fastvg.experiments.datasets import load_usable

    bad: list[tuple[Path, str]] = [] if unusable is None else unusable
    tree = scan_imagefolder(root)
    if left_out is not None:
        left_out.extend(tree.left_out)
    root = tree.root
    eligible = {name: images for name, images in tree.images.items() if len(images) >= turns_per_object}
    if len(eligible) < objects:
        raise DatasetError(too_few_objects(root, [len(v) for v in tree.images.values()], objects, turns_per_object))
    names = sorted(eligible)
    picked = [names[i] for i in sorted(rng.choice(len(names), size=objects, replace=False))]
    out = {}
    for name in picked:
        images = eligible[name]
        drawn = [int(i) for i in rng.choice(len(images), size=turns_per_object, replace=False)]
        # the replacements are drawn only when a damaged file is met, so a readable tree's session (every
        # later draw of rng) is the same as without the check
        spare: Iterator[int] | None = None
        kept: list[Path] = []
        for first in drawn:
            i: int | None = first
            while i is not None and load_usable(images[i], bad) is None:
                if spare is None:
                    spare = (int(j) for j in rng.permutation(len(images)) if int(j) not in drawn)
                i = next(spare, None)
            if i is None:
                raise DatasetError(
                    f"{root / name} has fewer than {turns_per_object} readable images "
                    f"(first unreadable: {bad[-1][1]}); ask for fewer --turns-per-object."
                )
            kept.append(images[i])
        out[name] = kept
    return out


def simulate(
    root: str | Path | None = None,
    objects: int = 20,
    turns_per_object: int = 12,
    seed: int = 0,
    encoder: str | Encoder | None = None,
    head: str | None = None,
    settings: Settings | None = None,
    frames: Mapping[str, Sequence[np.ndarray | Path]] | None = None,
    memory_dir: str | Path | None = None,
    unusable: list[tuple[Path, str]] | None = None,
    left_out: list[tuple[str, str]] | None = None,
) -> SimulationResult:
    """Run one simulated session on a fresh memory (a temporary one unless memory_dir is given).

    root: an ImageFolder tree, or frames: label -> the frames to show (then
    objects / turns_per_object are read from it; labels must be valid labels).
    unusable: gets (file, reason) of the tree's images left out because they cannot be read; left_out: the
    (folder or file, reason) of what the tree's scan did not take (ImageFolderTree.left_out).
    """
    from fastvg.agent import Agent

    if objects < 1 or turns_per_object < 1:
        raise DatasetError("--objects and --turns-per-object must be at least 1.")
    rng = np.random.default_rng(seed)
    if frames is None:
        if root is None:
            raise DatasetError("Give an ImageFolder tree to simulate on.")
        chosen: Mapping[str, Sequence[np.ndarray | Path]] = choose_frames(
            root, objects, turns_per_object, rng, unusable, left_out
        )
    else:
        chosen = {k: list(v)[:turns_per_object] for k, v in frames.items()}
        if any(len(v) < turns_per_object for v in chosen.values()):
            raise DatasetError(f"every object needs {turns_per_object} frames.")
    labels = {name: normalise_label(name) for name in chosen}
    settings = settings or Settings()
    if head is not None:
        settings = Settings(encoder=settings.encoder, head=head, dialogue=settings.dialogue, seed=settings.seed)
    enc = (
        load_encoder(encoder if encoder is not None else settings.encoder)
        if not isinstance(encoder, Encoder)
        else encoder
    )
    settings = Settings(encoder=enc.name, head=settings.head, dialogue=settings.dialogue, seed=settings.seed)
    pixels = {
        name: [load_image(item) if isinstance(item, (str, Path)) else np.asarray(item) for item in items]
        for name, items in chosen.items()
    }
    enc, encode_ms = prefetch(enc, [f for name in sorted(pixels) for f in pixels[name]])
    learn = settings.dialogue.learn_threshold
    turns: list[Turn] = []
    with tempfile.TemporaryDirectory(prefix="fastvg-simulate-") as tmp:
        where = Path(memory_dir) if memory_dir is not None else Path(tmp) / "memory"
        with Agent.open(where, settings=settings, encoder=enc) as agent:
            for name, k in schedule(sorted(chosen), turns_per_object, rng):
                truth = labels[name]
                frame = pixels[name][k]
                counts = agent.known_labels()
                first = counts.get(truth, 0) == 0
                others = sum(1 for lbl, n in counts.items() if lbl != truth and n >= learn)
                view = agent.view
                t0 = time.perf_counter()
                reply = agent.respond(ASK, frame)
                tier = agent.state.tier or "unknown"
                named = named_label(agent, reply)
                said: list[str] = []
                if named == truth:
                    said.append("yes")
                    agent.respond("yes")
                else:
                    if named is not None:
                        said.append("no")
                        agent.respond("no")
                    said.append(tutor_name(truth))
                    agent.respond(said[-1])
                turns.append(
                    Turn(
                        truth,
                        first,
                        tier,
                        named,
                        named == truth,
                        tuple(said),
                        others,
                        1000 * (time.perf_counter() - t0),
                        view,
                    )
                )
            enc_name, head_name = agent.encoder.name, agent.settings.head
    return summarise(
        turns,
        str(root) if root is not None else "frames",
        len(chosen),
        turns_per_object,
        seed,
        enc_name,
        head_name,
        encode_ms,
    )


def _pct(part: int, whole: int) -> float | None:
    return 100.0 * part / whole if whole else None


def summarise(
    turns: list[Turn],
    dataset: str,
    objects: int,
    turns_per_object: int,
    seed: int,
    encoder: str,
    head: str,
    encode_ms: float = 0.0,
) -> SimulationResult:
    """The figures of a list of turns (their ms: the agent's, encoding not included; encode_ms is added)."""
    n = len(turns)
    sure = [t for t in turns if t.tier == "sure"]
    novel = [t for t in turns if t.first and t.others_learned >= 2]
    words = sum(len(u.split()) for t in turns for u in t.tutor)
    return SimulationResult(
        dataset,
        objects,
        turns_per_object,
        seed,
        encoder,
        head,
        named_right=_pct(sum(t.right for t in turns), n) or 0.0,
        sure_precision=_pct(sum(t.right for t in sure), len(sure)),
        sure_share=_pct(len(sure), n) or 0.0,
        novel_named_sure=_pct(sum(t.tier == "sure" for t in novel), len(novel)),
        novel_admitted=_pct(sum(t.tier in ("unsure", "unknown") for t in novel), len(novel)),
        tutor_words_per_turn=words / n if n else 0.0,
        ms_per_turn=encode_ms + sum(t.ms for t in turns) / n if n else 0.0,
        novel_turns=len(novel),
        encode_ms=encode_ms,
        view_turns=dict(Counter(t.view for t in turns)),
        turns=turns,
    )
