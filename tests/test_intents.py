"""Utterance -> intent: the forms SPEC 2.6 and the issue list, with case, punctuation and contractions."""

import pytest

from fastvg.dialogue.intents import needs_frame, parse


@pytest.mark.parametrize(
    "text,kind,label",
    [
        ("This is an apple.", "teach", "apple"),
        ("this is a banana", "teach", "banana"),
        ("THIS IS A DESK LAMP!", "teach", "desk lamp"),
        ("It's a rubber duck", "teach", "rubber duck"),
        ("that is the cup", "teach", "cup"),
        ("this is what a pen looks like", "teach", "pen"),
        ("What is this?", "ask", None),
        ("what's this", "ask", None),
        ("Whats this??", "ask", None),
        ("what is that", "ask", None),
        ("yes", "yes", None),
        ("Yes!", "yes", None),
        ("yeah", "yes", None),
        ("no", "no", None),
        ("No.", "no", None),
        ("no, it is a banana", "no", "banana"),
        ("no, this is an apple", "no", "apple"),
        ("forget the apple", "forget", "apple"),
        ("Forget desk lamp", "forget", "desk lamp"),
        ("forget everything", "forget_all", None),
        ("That is not what I said", "undo", None),
        ("that's not what i said.", "undo", None),
        ("wrong", "undo", None),
        ("what do you know?", "list", None),
        ("help", "help", None),
        ("exit", "exit", None),
        ("a banana", "name", "banana"),
        ("banana", "name", "banana"),
        ("the quick brown fox jumps over the lazy dog", "unknown", None),
        ("", "unknown", None),
        ("   ", "unknown", None),
    ],
)
def test_parse(text, kind, label):
    intent = parse(text)
    assert intent.kind == kind
    assert intent.label == label


def test_needs_frame_only_for_teach_and_ask():
    assert needs_frame("this is an apple")
    assert needs_frame("what's this?")
    assert not needs_frame("yes")
    assert not needs_frame("forget the apple")
