"""Grounding: which region of a frame a word refers to (locate, detect, pointing, left of / right of).

It sits between vision and the agent: class-agnostic region proposals from
the pixels (:mod:`fastvg.grounding.proposals`), the candidate crops encoded
and scored by the agent's head (:mod:`fastvg.grounding.detector`),
and the spatial words computed from the boxes
(:mod:`fastvg.grounding.relations`). Results are :class:`Detection` objects
with boxes in pixels of the frame given.

    with Agent.open(dir) as agent:
        agent.detect(frame)            # [Detection("apple", 0.91, (12, 40, 180, 210)), ...]
        agent.locate(frame, "cup")     # the cups only, best first
"""

from __future__ import annotations

from fastvg.grounding.types import Box, Detection, Pointing, clip_box, parse_box, parse_pointing, pointing_fields

__all__ = ["Box", "Detection", "Pointing", "clip_box", "parse_box", "parse_pointing", "pointing_fields"]
