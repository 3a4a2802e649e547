"""Label normalisation: how a name the tutor says becomes a stored label, and back.

"Desk  Lamp" is stored as ``desk_lamp`` and spoken as "desk lamp". Labels are
also folder names on export, so nothing that could act as a path gets in.
Text from outside that is stored but is not a label (an example's source: a
file or zip member name) is cleaned with :func:`clean_text`; whatever a command
prints that came from outside goes through :func:`printable`.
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
                "use letters, digits and spaces."
            )
    if "/" in text or "\\" in text:
        raise InvalidLabelError(f"The label {shown!r} holds a slash; labels cannot be paths. Use a plain name.")
    label = unicodedata.normalize("NFC", text).strip().lower()
    label = _SEPARATORS.sub("_", label).strip("_")
    if not label:
        raise InvalidLabelError('The label is empty; tell me a name, for example "This is an apple".')
    if len(label) > MAX_LABEL_CHARS:
        raise InvalidLabelError(
            f"The label is {len(label)} characters long; the limit is {MAX_LABEL_CHARS}. Use a shorter name."
        )
    if set(label) <= {".", "_"}:
        raise InvalidLabelError(f"The label {shown!r} is only dots; use a real name.")
    if label.startswith("."):
        raise InvalidLabelError(f"The label {shown!r} starts with a dot; use a name that starts with a letter.")
    return label


def spoken_label(label: str) -> str:
    """How a stored label is said: underscores become spaces."""
    return label.replace("_", " ")


def clean_text(text: str, limit: int = 500) -> str:
    """Text from outside (a file or zip member name) made safe to store and print: control characters,
    bidi overrides and other invisible characters removed (tabs and line breaks become spaces), at most
    limit characters. What an example's ``source`` holds."""
    out = []
    for ch in str(text):
        if ch in "\t\n\r\x0b\x0c\x85\u2028\u2029":
            out.append(" ")
        elif unicodedata.category(ch) not in _FORBIDDEN_CATEGORIES:
            out.append(ch)
    return "".join(out)[:limit]


def printable(text: object) -> str:
    """Text made harmless for a terminal: each control, bidi-override or invisible character written as
    an escape (``\\x1b``, ``\\u202e``), so nothing printed can move the cursor, set the window title or
    reorder what follows. Used on everything a command prints that came from a user, a file or a store."""
    s = str(text)
    if all(unicodedata.category(ch) not in _FORBIDDEN_CATEGORIES for ch in s):
        return s
    return "".join(
        ch
        if unicodedata.category(ch) not in _FORBIDDEN_CATEGORIES
        else (
            f"\\x{ord(ch):02x}"
            if ord(ch) < 0x100
            else f"\\u{ord(ch):04x}"
            if ord(ch) < 0x10000
            else f"\\U{ord(ch):08x}"
        )
        for ch in s
    )
