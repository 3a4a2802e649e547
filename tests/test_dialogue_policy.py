"""The tutor policy, reply by reply, against SPEC 2.6 wording (a pure function: no model, no disk)."""

import pytest

from fastvg.config import DialogueSettings
from fastvg.dialogue.intents import parse
from fastvg.dialogue.policy import DialogueState, Knowledge, Prediction, decide, with_article

IDLE = DialogueState()


def run(text, counts=None, scores=None, state=IDLE, last=None, has_frame=True, settings=DialogueSettings()):
    return decide(state, parse(text), Knowledge(counts or {}, last, has_frame), scores, settings)


def test_articles_follow_the_word():
    assert with_article("apple") == "an apple"
    assert with_article("banana") == "a banana"
    assert with_article("desk_lamp") == "a desk lamp"
    assert with_article("umbrella") == "an umbrella"


@pytest.mark.parametrize(
    "before,reply,retrain",
    [
        (0, "Please, show me more examples of apple.", False),
        (3, "Please, show me more examples of apple.", False),
        (4, "I am learning apple.", True),
        (5, "I am updating my systems on apple.", True),
        (12, "I am updating my systems on apple.", True),
    ],
)
def test_teach_five_example_rule(before, reply, retrain):
    d = run("This is an apple.", {"apple": before} if before else {})
    assert d.text == reply
    (act,) = d.actions
    assert (act.kind, act.label, act.frame, act.retrain) == ("store", "apple", "current", retrain)


def test_teach_spoken_label_with_spaces():
    d = run("this is a desk lamp", {"desk_lamp": 4})
    assert d.text == "I am learning desk lamp."
    assert d.actions[0].label == "desk_lamp"


def test_threshold_configurable():
    d = run("this is an apple", {"apple": 2}, settings=DialogueSettings(learn_threshold=3))
    assert d.text == "I am learning apple."


@pytest.mark.parametrize(
    "score,reply,awaiting",
    [
        (0.95, "This is an apple. Am I right?", "confirm"),
        (0.80, "This is an apple. Am I right?", "confirm"),
        (0.79, "I think this is an apple. Am I right?", "confirm"),
        (0.50, "I think this is an apple. Am I right?", "confirm"),
        (0.49, "I am not sure. Is this an apple?", "confirm"),
        (0.30, "I am not sure. Is this an apple?", "confirm"),
        (0.29, "I don't know what this is. Please, tell me.", "label"),
    ],
)
def test_confidence_tiers(score, reply, awaiting):
    d = run("what is this?", {"apple": 5, "cup": 5}, [Prediction("apple", score), Prediction("cup", 1 - score)])
    assert d.text == reply
    assert d.state.awaiting == awaiting
    assert d.actions == ()
    assert d.confidence == score


def test_tiers_configurable():
    s = DialogueSettings(sure=0.9, likely=0.6, unsure=0.4)
    d = run("what is this", {"cup": 5}, [Prediction("cup", 0.85)], settings=s)
    assert d.text == "I think this is a cup. Am I right?"


def ask(score, counts=None):
    counts = counts or {"apple": 5, "cup": 5}
    return run("what is this", counts, [Prediction("apple", score), Prediction("cup", 1 - score)]).state


def test_confident_yes_keeps_frame_without_retraining():
    d = run("yes", {"apple": 5}, state=ask(0.9))
    assert d.text == "Great!"
    (act,) = d.actions
    assert (act.kind, act.label, act.frame, act.retrain) == ("store", "apple", "pending", False)
    assert d.state == IDLE


def test_likely_yes_is_great_too():
    assert run("yes", {"apple": 5}, state=ask(0.6)).text == "Great!"


def test_confident_no_then_new_label():
    d = run("no", {"apple": 5, "cup": 5}, state=ask(0.9))
    assert d.text == "What is this, then?"
    assert d.actions == ()
    d2 = run("a banana", {"apple": 5, "cup": 5}, state=d.state)
    assert d2.text == "I didn't know about banana. Please, show me more examples of it."
    assert d2.actions[0].label == "banana" and d2.actions[0].frame == "pending"


def test_correction_to_a_label_with_four_examples_learns_it():
    state = run("no", {"apple": 5}, state=ask(0.9)).state
    d = run("it is a banana", {"apple": 5, "banana": 4}, state=state)
    assert d.text == "I didn't know about banana, but I am learning about it right now."
    assert d.actions[0].retrain


def test_correction_to_a_known_label_updates():
    state = run("no", {"apple": 5, "cup": 5}, state=ask(0.9)).state
    d = run("cup", {"apple": 5, "cup": 5}, state=state)
    assert d.text == "I am updating my systems on cup."
    assert d.actions[0].retrain and d.actions[0].label == "cup"


def test_no_with_label_in_one_go():
    d = run("no, it is a cup", {"apple": 5, "cup": 5}, state=ask(0.9))
    assert d.text == "I am updating my systems on cup."


def test_not_sure_yes_updates_the_guess():
    d = run("yes", {"apple": 5, "cup": 5}, state=ask(0.4))
    assert d.text == "I am updating my systems on apple."
    assert d.actions[0].retrain and d.actions[0].frame == "pending"


def test_not_sure_corrected_label():
    d = run("this is a cup", {"apple": 5, "cup": 7}, state=ask(0.4))
    assert d.text == "I am updating my systems on cup."


def test_dont_know_then_label():
    state = ask(0.2)
    assert state.awaiting == "label"
    d = run("this is a pen", {"apple": 5, "cup": 5}, state=state)
    assert d.text == "I didn't know about pen. Please, show me more examples of it."
    d = run("pen", {"apple": 5, "cup": 5, "pen": 5}, state=state)
    assert d.text == "I am updating my systems on pen."


def test_nothing_learned_means_dont_know():
    d = run("what is this", {}, [])
    assert d.text == "I don't know what this is. Please, tell me."


def test_not_understood_repeats_the_question():
    state = ask(0.9)
    d = run("the quick brown fox jumps over the lazy dog", {"apple": 5}, state=state)
    assert d.text == "Sorry, I didn't understand you. This is an apple. Am I right?"
    assert d.state == state


def test_not_understood_outside_a_question_gives_a_hint():
    d = run("colourless green ideas sleep furiously tonight")
    assert d.text.startswith("Sorry, I didn't understand you.")
    assert "help" in d.text


def test_forget_label():
    d = run("forget the apple", {"apple": 5})
    assert d.text == "I have forgotten apple."
    assert d.actions[0].kind == "forget" and d.actions[0].label == "apple"
    assert run("forget the pear", {"apple": 5}).text == "I don't know anything about pear."


def test_forget_everything_asks_first():
    d = run("forget everything", {"apple": 5})
    assert d.actions == () and d.state.awaiting == "forget_all"
    assert "yes or no" in d.text
    yes = run("yes", {"apple": 5}, state=d.state)
    assert yes.text == "I have forgotten everything." and yes.actions[0].kind == "forget_all"
    no = run("no", {"apple": 5}, state=d.state)
    assert no.actions == () and no.text == "OK, I will remember everything."


def test_undo():
    d = run("that is not what I said", {"apple": 3}, last="apple")
    assert d.text == "OK, I have removed the last example of apple."
    assert d.actions[0].kind == "undo"
    assert run("wrong", {}, last=None).text == "There is nothing to undo."


def test_what_do_you_know():
    d = run("what do you know?", {"apple": 5, "desk_lamp": 2})
    assert d.text == "I know: apple (5 examples), desk lamp (2 examples, still learning)."


def test_no_frame():
    assert run("this is an apple", has_frame=False).text == "I can't see anything. Show me the object first."
    assert run("this is an apple", has_frame=False).actions == ()


def test_bad_label_is_refused_with_a_message():
    d = run("this is a " + "x" * 10_000)
    assert d.actions == () and "limit" in d.text
    d = run("this is ../x")
    assert d.actions == () and "slash" in d.text


def test_exit_and_help():
    assert run("exit").actions[0].kind == "exit"
    assert "What is this?" in run("help").text


@pytest.mark.parametrize(
    "guess,question", [(None, "I don't know what this is. Please, tell me."), ("cup", "What is this, then?")]
)
def test_yes_or_no_after_dont_know_gets_a_sensible_reply(guess, question):
    from fastvg.dialogue.policy import NEVER_MIND, TELL_ME

    waiting = DialogueState("label", guess, "unknown", question)
    d = decide(waiting, parse("yes"), Knowledge({"cup": 5}))
    assert d.text == TELL_ME and d.state.awaiting == "label" and not d.actions
    d2 = decide(d.state, parse("this is a mug"), Knowledge({"cup": 5}))  # the name still comes after it
    assert d2.actions[0].kind == "store" and d2.actions[0].label == "mug" and d2.actions[0].frame == "pending"
    d = decide(waiting, parse("no"), Knowledge({"cup": 5}))
    assert d.text == NEVER_MIND and d.state.awaiting is None and not d.actions
    assert "didn't understand" not in TELL_ME + NEVER_MIND


def test_a_predictions_tier_decides_the_wording():
    """The agent's predictions carry the memory's tier; the fixed bounds are only a fallback."""
    d = run("what is this", {"cup": 5}, [Prediction("cup", 0.99, "unsure")])
    assert d.text == "I am not sure. Is this a cup?"
    d = run("what is this", {"cup": 5}, [Prediction("cup", 0.41, "sure")])
    assert d.text == "This is a cup. Am I right?"
