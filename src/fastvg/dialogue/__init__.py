"""The tutor dialogue: utterances to intents, and the pure policy that answers them (SPEC 2.6)."""

from fastvg.dialogue.intents import Intent, parse
from fastvg.dialogue.policy import Decision, DialogueState, Knowledge, Prediction, decide

__all__ = ["Decision", "DialogueState", "Intent", "Knowledge", "Prediction", "decide", "parse"]
