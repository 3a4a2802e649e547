"""The scene questions' wording, line by line: "Where is the X?", "What do you see?", "Is there a/an X?",
"What is left/right of the X?" (fastvg.dialogue.policy.decide_scene: pure, no model)."""

import pytest

from fastvg.config import DialogueSettings
from fastvg.dialogue.intents import needs_frame, parse
from fastvg.dialogue.policy import DialogueState, Knowledge, decide_scene
from fastvg.grounding import Detection

COUNTS = {"apple": 5, "cup": 7, "pen": 5, "umbrella": 6, "desk_lamp": 5, "book": 2}
W = 640


def det(label, score, x0, x1=None):
    return Detection(label, score, (x0, 100, x1 if x1 is not None else x0 + 100, 200))


def ask(text, found, counts=COUNTS, has_frame=True, state=DialogueState()):
    return decide_scene(state, parse(text), Knowledge(counts, None, has_frame), found, W, DialogueSettings())


@pytest.mark.parametrize(
    "text,kind,label",
    [
        ("Where is the apple?", "where", "apple"),
        ("where's my cup", "where", "cup"),
        ("Where are the pens?", "where", "pens"),
        ("Find the desk lamp.", "where", "desk lamp"),
        ("What do you see?", "see", None),
        ("What can you see?", "see", None),
        ("Is there anything?", "see", None),
        ("Is there an apple?", "is_there", "apple"),
        ("Do you see a cup?", "is_there", "cup"),
        ("Can you see the umbrella here?", "is_there", "umbrella"),
        ("What is left of the cup?", "left_of", "cup"),
        ("What's to the right of the apple?", "right_of", "apple"),
        ("what is on the left of the desk lamp", "left_of", "desk lamp"),
    ],
)
def test_scene_intents(text, kind, label):
    intent = parse(text)
    assert (intent.kind, intent.label) == (kind, label)
    assert needs_frame(text)


def test_the_old_intents_are_unchanged():
    assert parse("What is this?").kind == "ask"
    assert parse("This is a cup.").kind == "teach"
    assert parse("where").kind == "name"  # a bare word is still an answer to "What is this, then?"


@pytest.mark.parametrize("x0,place", [(0, "on the left"), (270, "in the middle"), (520, "on the right")])
def test_where_places(x0, place):
    d = ask("Where is the cup?", [det("cup", 0.95, x0)])
    assert d.text == f"The cup is {place}."
    assert (d.label, d.confidence, d.actions) == ("cup", 0.95, ())


@pytest.mark.parametrize(
    "score,text",
    [
        (0.9, "The apple is on the left."),
        (0.6, "I think the apple is on the left."),
        (0.35, "I am not sure, but the apple may be on the left."),
    ],
)
def test_where_tiers(score, text):
    assert ask("Where is the apple?", [det("apple", score, 10)]).text == text


def test_where_not_seen_not_known_no_frame():
    assert ask("Where is the apple?", [det("cup", 0.9, 10)]).text == "I can't see an apple."
    assert ask("Where is the book?", []).text == "I can't see a book."  # 2 examples: still learning, but known
    assert ask("Where is the book?", [Detection("book", 0.9, (10, 100, 110, 200), "unsure")]).text == (
        "I am not sure, but the book may be on the left."
    )
    assert ask("Where is the kite?", [], counts={**COUNTS, "kite": 0}).text.startswith(
        "I don't know what a kite looks like yet."
    )
    assert ask("Where is the zebra?", []).text.startswith("I don't know what a zebra looks like yet.")
    assert ask("Where is the apple?", [], has_frame=False).text == "I can't see anything. Show me the object first."


@pytest.mark.parametrize(
    "score,text",
    [
        (0.9, "Yes, there is an umbrella on the right."),
        (0.6, "I think so: there is an umbrella on the right."),
        (0.35, "I am not sure. There may be an umbrella on the right."),
    ],
)
def test_is_there_tiers(score, text):
    assert ask("Is there an umbrella?", [det("umbrella", score, 500)]).text == text


def test_is_there_not():
    assert ask("Is there a pen?", [det("cup", 0.9, 10)]).text == "No, I can't see a pen."


def test_what_do_you_see():
    assert ask("What do you see?", []).text == "I don't see anything I know."
    assert ask("What do you see?", [det("apple", 0.9, 0)]).text == "I see an apple."
    assert ask("What do you see?", [det("apple", 0.9, 0), det("cup", 0.85, 300)]).text == "I see an apple and a cup."
    assert (
        ask("What do you see?", [det("apple", 0.9, 0), det("cup", 0.85, 200), det("desk_lamp", 0.81, 400)]).text
        == "I see an apple, a cup and a desk lamp."
    )
    assert (
        ask("What do you see?", [det("apple", 0.9, 0), det("cup", 0.6, 300)]).text
        == "I see an apple, and I think a cup."
    )
    assert (
        ask("What do you see?", [det("cup", 0.6, 300), det("pen", 0.4, 0)]).text
        == "I think I see a cup, and maybe a pen."
    )
    assert ask("What do you see?", [det("pen", 0.4, 0)]).text == "I am not sure, but I may see a pen."


def test_left_and_right_of():
    found = [det("apple", 0.9, 0), det("cup", 0.9, 250), det("pen", 0.9, 500)]
    assert ask("What is left of the cup?", found).text == "The apple is left of the cup."
    assert ask("What is right of the cup?", found).text == "The pen is right of the cup."
    assert ask("What is right of the apple?", found).text == "The cup is right of the apple."  # the nearest
    assert ask("What is left of the apple?", found).text == "I can't see anything left of the apple."
    d = ask("What is left of the pen?", found)
    assert (d.label, d.text) == ("cup", "The cup is left of the pen.")
    hedged = [det("apple", 0.6, 0), det("cup", 0.9, 250)]
    assert ask("What is left of the cup?", hedged).text == "I think the apple is left of the cup."
    assert ask("What is left of the umbrella?", found).text == "I can't see an umbrella."


def test_scene_questions_keep_a_pending_question():
    waiting = DialogueState("confirm", "apple", "sure", "This is an apple. Am I right?")
    d = ask("Where is the cup?", [det("cup", 0.9, 0)], state=waiting)
    assert d.state == waiting
