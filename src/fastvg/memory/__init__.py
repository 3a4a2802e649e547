"""The agent's knowledge on disk: labelled examples, their images and features."""

from fastvg.memory.labels import normalise_label, spoken_label
from fastvg.memory.store import CheckReport, Example, Memory

__all__ = ["CheckReport", "Example", "Memory", "normalise_label", "spoken_label"]
