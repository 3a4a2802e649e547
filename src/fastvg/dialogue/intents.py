"""Utterance -> intent. Tolerates case, punctuation, contractions ("what's this") and articles.

Intent kinds: teach (label), ask, yes, no (optional label), name (a bare
label, the answer to "What is this, then?"), forget (label), forget_all,
undo, list, help, exit, unknown.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal, get_args

#: What an utterance can mean (see the module docstring); the last five are questions about the scene.
IntentKind = Literal[
    "teach",
    "ask",
    "yes",
    "no",
    "name",
    "forget",
    "forget_all",
    "undo",
    "list",
    "help",
    "exit",
    "unknown",
    "where",
    "see",
    "is_there",
    "left_of",
    "right_of",
]
KINDS: tuple[IntentKind, ...] = get_args(IntentKind)


@dataclass(frozen=True)
class Intent:
    """What the tutor meant: a kind, the label it names (raw words, not yet normalised), the text."""

    kind: IntentKind
    label: str | None = None
    text: str = ""


_CONTRACTION_TEXT = {
    r"\bwhat's\b": "what is",
    r"\bwhats\b": "what is",
    r"\bit's\b": "it is",
    r"\bits\b": "it is",
    r"\bthat's\b": "that is",
    r"\bthats\b": "that is",
    r"\bthis's\b": "this is",
    r"\bisn't\b": "is not",
    r"\bdon't\b": "do not",
    r"\bdidn't\b": "did not",
    r"\bi'm\b": "i am",
}
_CONTRACTIONS = [(re.compile(pat), rep) for pat, rep in _CONTRACTION_TEXT.items()]
_PUNCTUATION = re.compile(r"[.,!?;:\"()\[\]{}]+")
_OUTER_QUOTES = re.compile(r"(^|\s)'+|'+(\s|$)")
_SPACES = re.compile(r"\s+")
_YES = {
    "yes",
    "yeah",
    "yep",
    "yup",
    "y",
    "correct",
    "right",
    "that is right",
    "that is correct",
    "sure",
    "yes it is",
    "yes you are right",
    "you are right",
    "exactly",
    "ok yes",
    "yes that is right",
}
_NO = {
    "no",
    "nope",
    "nah",
    "n",
    "no it is not",
    "it is not",
    "that is not right",
    "you are wrong",
    "not really",
    "incorrect",
    "no you are wrong",
}
_ASK = {
    "what is this",
    "what is that",
    "what is it",
    "what is this object",
    "what am i holding",
    "what is this thing",
    "and this",
    "what about this",
    "do you know what this is",
}
_UNDO = {
    "that is not what i said",
    "that was not what i said",
    "wrong",
    "undo",
    "that is wrong",
    "not what i said",
    "undo that",
}
_LIST = {
    "what do you know",
    "what have you learned",
    "what have you learnt",
    "what do you know about",
    "list",
    "what can you recognise",
    "what can you recognize",
    "what things do you know",
}
_FORGET_ALL = {
    "forget everything",
    "forget all",
    "forget it all",
    "forget all of it",
    "forget everything you know",
    "reset",
    "forget all labels",
}
_HELP = {"help", "?", "what can i say", "commands", "h"}
_EXIT = {"exit", "quit", "bye", "goodbye", "good bye", "stop", "q"}

_ARTICLE = r"(?:(?:a|an|the|my|some|one)\s+)?"
_TEACH = re.compile(rf"^(?:this|that|it|here)\s+(?:is|are)\s+(?:called\s+)?{_ARTICLE}(?P<label>.+)$")
_TEACH_ALT = re.compile(rf"^(?:this|that|it)\s+is\s+what\s+{_ARTICLE}(?P<label>.+?)\s+looks\s+like$")
_LEARN = re.compile(rf"^(?:learn|remember)\s+(?:this\s+(?:as\s+)?)?{_ARTICLE}(?P<label>.+)$")
_FORGET = re.compile(rf"^(?:forget|unlearn)\s+(?:about\s+)?{_ARTICLE}(?P<label>.+)$")
_NO_LABEL = re.compile(rf"^(?:no|nope|wrong)\s+(?:(?:this|that|it)\s+is\s+)?{_ARTICLE}(?P<label>.+)$")
_NAME = re.compile(rf"^{_ARTICLE}(?P<label>[^\s].{{0,63}})$")
_MAX_NAME_WORDS = 4
#: Whole utterances of each kind, then patterns that carry a label, in the order they are tried.
_PHRASES: tuple[tuple[IntentKind, set[str]], ...] = (
    ("exit", _EXIT),
    ("help", _HELP),
    ("yes", _YES),
    ("no", _NO),
    ("ask", _ASK),
    ("undo", _UNDO),
    ("list", _LIST),
    ("forget_all", _FORGET_ALL),
)
_PATTERNS: tuple[tuple[IntentKind, re.Pattern[str]], ...] = (
    ("teach", _TEACH_ALT),
    ("teach", _TEACH),
    ("teach", _LEARN),
    ("forget", _FORGET),
    ("no", _NO_LABEL),
)

# -- questions about the scene (grounding): "Where is the X?", "What do you see?", "Is there a/an X?",
#    "What is left/right of the X?"
_SEE = {
    "what do you see",
    "what can you see",
    "what is there",
    "what objects do you see",
    "what is in the picture",
    "what is in front of you",
    "describe the scene",
    "what do you see here",
    "what is on the table",
    "is there anything",
    "what objects are there",
    "what things do you see",
}
_WHERE = re.compile(rf"^(?:where\s+(?:is|are)|where's|find|show\s+me)\s+{_ARTICLE}(?P<label>.+?)(?:\s+here)?$")
_IS_THERE = re.compile(
    rf"^(?:is\s+there|are\s+there|do\s+you\s+see|can\s+you\s+see)\s+{_ARTICLE}"
    rf"(?P<label>.+?)(?:\s+here|\s+in\s+the\s+picture)?$"
)
_SIDE_OF = re.compile(rf"^what\s+is\s+(?:on\s+|to\s+)?(?:the\s+)?(?P<side>left|right)\s+of\s+{_ARTICLE}(?P<label>.+)$")


def parse_scene(t: str, raw: str) -> Intent | None:
    """The scene intent of a normalised utterance, or None when it is not a question about the scene."""
    if t in _SEE:
        return Intent("see", text=raw)
    m = _SIDE_OF.match(t)
    if m:
        return Intent("left_of" if m.group("side") == "left" else "right_of", label=m.group("label").strip(), text=raw)
    scene_patterns: tuple[tuple[IntentKind, re.Pattern[str]], ...] = (("where", _WHERE), ("is_there", _IS_THERE))
    for kind, pattern in scene_patterns:
        m = pattern.match(t)
        if m and m.group("label").strip() not in ("", "a", "an", "the", "it", "this", "that", "anything"):
            return Intent(kind, label=m.group("label").strip(), text=raw)
    return None


def normalise_text(text: str) -> str:
    """Lower case, contractions expanded, punctuation other than inner apostrophes and hyphens removed."""
    t = text.strip().lower().replace("\u2019", "'")
    for pat, rep in _CONTRACTIONS:
        t = pat.sub(rep, t)
    t = _PUNCTUATION.sub(" ", t)
    t = _OUTER_QUOTES.sub(" ", t)
    return _SPACES.sub(" ", t).strip()


def parse(text: str) -> Intent:
    """The intent of one utterance. Never raises."""
    raw = text if isinstance(text, str) else ""
    t = normalise_text(raw)
    if t == "" and raw.strip() in ("?", "??"):
        return Intent("help", text=raw)
    if not t:
        return Intent("unknown", text=raw)
    scene = parse_scene(t, raw)
    if scene is not None:
        return scene
    for kind, phrases in _PHRASES:
        if t in phrases:
            return Intent(kind, text=raw)
    for kind, pattern in _PATTERNS:
        m = pattern.match(t)
        if m:
            label = m.group("label").strip()
            if kind == "teach" and label in ("not what i said", "wrong"):
                return Intent("undo", text=raw)
            if kind == "teach" and label.startswith("not "):
                return Intent("no", text=raw)
            if label in ("a", "an", "the"):
                return Intent("unknown", text=raw)  # "This is a" with the name missing
            if label:
                return Intent(kind, label=label, text=raw)
    m = _NAME.match(t)
    if m and len(m.group("label").split()) <= _MAX_NAME_WORDS:
        return Intent("name", label=m.group("label").strip(), text=raw)
    return Intent("unknown", text=raw)


def needs_frame(text: str) -> bool:
    """Whether an utterance is about the frame in front of the camera (teaching, asking, the scene)."""
    return parse(text).kind in ("teach", "ask", "where", "see", "is_there", "left_of", "right_of")
