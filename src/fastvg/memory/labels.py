"""Label normalisation: how a name the tutor says becomes a stored label, and back.

"Desk  Lamp" is stored as ``desk_lamp`` and spoken as "desk lamp". Labels are
also folder names on export, so nothing that could act as a path gets in.
"""
from __future__ import annotations

import re
import unicodedata

from fastvg.errors import InvalidLabelError

MAX_LABEL_CHARS = 64
# control, format (bidi overrides, zero-width), surrogate, private-use, unassigned, line/para separators
_FORBIDDEN_CATEGORIES = {"Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"}
_SEPARATORS = re.compile(r"[\s_]+")


def normalise_label(text: str) -> str:
    """The stored form of a label: NFC, lower case, runs of spaces/underscores/hyphens-as-spaces -> "_".

    Raises InvalidLabelError for empty, over-long, path-like or control-character labels.
    """
    if not isinstance(text, str):
        raise InvalidLabelError(f"A label must be text, got {type(text).__name__}.")
    shown = text if len(text) <= 40 else text[:40] + "..."
    for ch in text:
        if unicodedata.category(ch) in _FORBIDDEN_CATEGORIES and ch not in " \t":
            raise InvalidLabelError(
                f"The label {shown!r} holds a control or invisible character (U+{ord(ch):04X}); "
                "use letters, digits and spaces.")
    if "/" in text or "\\" in text:
        raise InvalidLabelError(f"The label {shown!r} holds a slash; labels cannot be paths. Use a plain name.")
    label = unicodedata.normalize("NFC", text).strip().lower()
    label = _SEPARATORS.sub("_", label).strip("_")
    if not label:
        raise InvalidLabelError("The label is empty; tell me a name, for example \"This is an apple\".")
    if len(label) > MAX_LABEL_CHARS:
        raise InvalidLabelError(
            f"The label is {len(label)} characters long; the limit is {MAX_LABEL_CHARS}. Use a shorter name.")
    if set(label) <= {".", "_"}:
        raise InvalidLabelError(f"The label {shown!r} is only dots; use a real name.")
    if label.startswith("."):
        raise InvalidLabelError(f"The label {shown!r} starts with a dot; use a name that starts with a letter.")
    return label


def spoken_label(label: str) -> str:
    """How a stored label is said: underscores become spaces."""
    return label.replace("_", " ")
