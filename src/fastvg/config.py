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

#: The encoder used when none is named: $FASTVG_ENCODER (read at import), else EfficientNet-Lite0.
DEFAULT_ENCODER = os.environ.get(ENCODER_ENV) or "efficientnet-lite0"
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

    learn_threshold: examples a label needs before it is *learned*.
    sure / likely / unsure: lower bounds of the confidence tiers
    ("This is", "I think this is", "I am not sure"); below ``unsure`` the agent
    says it does not know.
    """

    learn_threshold: int = 5
    sure: float = 0.8
    likely: float = 0.5
    unsure: float = 0.3

    def __post_init__(self) -> None:
        if self.learn_threshold < 1:
            raise ValueError("learn_threshold must be at least 1")
        if not (0.0 <= self.unsure <= self.likely <= self.sure <= 1.0):
            raise ValueError("tiers must satisfy 0 <= unsure <= likely <= sure <= 1")


@dataclass(frozen=True)
class Settings:
    """Everything an Agent needs besides its memory directory: the one place for the names it runs.

    encoder / head: registry names (``fastvg.vision.encoders.available_encoders``,
    ``fastvg.fewshot.available_heads``); head_params: keyword arguments of the
    head's constructor (e.g. ``{"none_cosine": None}``); seed: the head's seed.
    """

    encoder: str = DEFAULT_ENCODER
    head: str = DEFAULT_HEAD
    dialogue: DialogueSettings = field(default_factory=DialogueSettings)
    seed: int = 0
    head_params: Mapping[str, Any] = field(default_factory=dict)
