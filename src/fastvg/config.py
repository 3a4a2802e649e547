"""One settings object: paths, dialogue thresholds, encoder and head names."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import platformdirs

#: Environment variable that overrides the default memory directory.
MEMORY_ENV = "FASTVG_MEMORY"
#: Environment variable that overrides the feature cache directory.
CACHE_ENV = "FASTVG_CACHE"

#: Environment variable that names the encoder used when none is named (e.g. colour-histogram in fast tests).
ENCODER_ENV = "FASTVG_ENCODER"

#: The encoder used when none is named: $FASTVG_ENCODER (read at import), else EfficientNet-Lite0 on ONNX
#: Runtime, float, its last feature map pooled by the generalised mean (p = 3) and L2-normalised inside the
#: graph (-gem-l2, docs/accuracy.md round 3): on SOTA, thesis protocol, 100 episodes, 83.6 / 64.9 / 86.4%
#: against plain lite0's 80.5 / 62.8 / 86.0% (5-way 1-shot, 20-way 1-shot, 20-way 5-shot), +0.9 to +2.6
#: over plain SimpleShot on every made set, at 1.04x lite0's time per frame. The int8 forms stay options:
#: their features depend on the CPU (saturating u8 x s8 kernels without VNNI), while a memory's features
#: must mean the same on every machine it moves to. A memory made with another encoder opens as it is: its
#: stored images are encoded once with this one.
DEFAULT_ENCODER = os.environ.get(ENCODER_ENV) or "efficientnet-lite0-gem-l2"
DEFAULT_HEAD = "prototype"


def default_memory_dir() -> Path:
    """The memory directory used when none is given: $FASTVG_MEMORY, else the per-user data dir."""
    env = os.environ.get(MEMORY_ENV)
    if env:
        return Path(env).expanduser()
    return Path(platformdirs.user_data_dir("fastvg")) / "memory"


def default_cache_dir() -> Path:
    """Where features of data sets (not of the memory) are cached: $FASTVG_CACHE, else the per-user cache dir."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    return Path(platformdirs.user_cache_dir("fastvg"))


@dataclass(frozen=True)
class DialogueSettings:
    """The tutor policy's numbers (SPEC 2.5, 2.6).

    learn_threshold: examples a label needs before it is *learned*; a label
    with fewer takes part in recognition, but its answer is at most
    "I am not sure. Is this a/an X?".
    calibrated: the tiers come from the memory's own confidence model
    (fastvg.fewshot.calibration), fitted on its examples each time the head
    changes: "This is" is said where the memory's held-out frames were right
    at least ``sure_precision`` of the time, "I think" ``likely_precision``;
    below a confidence of ``guess_from`` the agent says it does not know
    (from it, it asks "I am not sure. Is this a/an X?": a wrong guess costs the
    tutor one word, "no", a right one saves saying the name).
    calibrated=False: fixed bounds on the head's top score instead
    (``sure`` / ``likely`` / ``unsure``, the tiers before calibration; for tests
    and comparisons).
    """

    learn_threshold: int = 5
    sure: float = 0.8
    likely: float = 0.5
    unsure: float = 0.3
    calibrated: bool = True
    sure_precision: float = 0.95
    likely_precision: float = 0.8
    guess_from: float = 0.1

    def __post_init__(self) -> None:
        if self.learn_threshold < 1:
            raise ValueError("learn_threshold must be at least 1")
        if not (0.0 <= self.unsure <= self.likely <= self.sure <= 1.0):
            raise ValueError("tiers must satisfy 0 <= unsure <= likely <= sure <= 1")
        if not (0.0 < self.likely_precision <= self.sure_precision < 1.0):
            raise ValueError("precisions must satisfy 0 < likely_precision <= sure_precision < 1")
        if not 0.0 <= self.guess_from <= 1.0:
            raise ValueError("guess_from must be in [0, 1]")


#: The dialogue's tiers, best first ("This is", "I think", "I am not sure", "I don't know").
TIERS = ("sure", "likely", "unsure", "unknown")


def tier_between(confidence: float, sure: float, likely: float, unsure: float) -> str:
    """The tier of a confidence given the lowest confidence of each tier (the one rule every tier follows)."""
    if confidence >= sure:
        return "sure"
    if confidence >= likely:
        return "likely"
    if confidence >= unsure:
        return "unsure"
    return "unknown"


def tier_of(confidence: float, settings: DialogueSettings) -> str:
    """The tier of a score under fixed bounds: "sure" (>= sure), "likely" (>= likely), "unsure" (>= unsure)
    or "unknown". The agent's own predictions carry the tier of the memory's confidence model instead."""
    return tier_between(confidence, settings.sure, settings.likely, settings.unsure)


def capped_tier(tier: str, examples: int, settings: DialogueSettings) -> str:
    """A label with fewer than learn_threshold examples answers at most "unsure" (its "yes" stores the frame)."""
    if examples < settings.learn_threshold and tier in ("sure", "likely"):
        return "unsure"
    return tier


@dataclass(frozen=True)
class Settings:
    """Everything an Agent needs besides its memory directory: the one place for the names it runs.

    encoder / head: registry names (``fastvg.vision.encoders.available_encoders``,
    ``fastvg.fewshot.available_heads``); head_params: keyword arguments of the
    head's constructor (e.g. ``{"none_cosine": None}``); seed: the head's seed.
    stream_fusion: frames of a live camera (given with a ``stream`` key: the
    live guess and "What is this?") are recognised by the mean features of the
    camera's last frames that show the same object (fastvg.vision.stream);
    False: every frame alone. A single image, teaching and pointing are always one frame.
    """

    encoder: str = DEFAULT_ENCODER
    head: str = DEFAULT_HEAD
    dialogue: DialogueSettings = field(default_factory=DialogueSettings)
    seed: int = 0
    head_params: Mapping[str, Any] = field(default_factory=dict)
    stream_fusion: bool = True
