"""Property-based fuzzing of the utterance parser and the dialogue policy.

Thousands of random utterances (templates with random words, and arbitrary
Unicode: control characters, right-to-left text, emoji), random dialogue states,
label counts and score vectors: the parser and the policy never raise, and every
reply is one of the forms SPEC 2.6 gives (plus the few extra replies policy.py
documents: help, forgetting, undo, listing). CASES counts the cases run, for
benchmarks/robustness.py.
"""

from __future__ import annotations

import collections
import os
import re

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fastvg.config import DialogueSettings
from fastvg.dialogue.intents import KINDS, Intent, parse
from fastvg.dialogue.policy import (
    DONT_KNOW,
    HELP_TEXT,
    HINT,
    NEVER_MIND,
    NO_FRAME,
    NOT_UNDERSTOOD,
    TELL_ME,
    WHAT_THEN,
    Action,
    DialogueState,
    Knowledge,
    Prediction,
    decide,
    tier_of,
    with_article,
)
from fastvg.errors import InvalidLabelError
from fastvg.memory.labels import normalise_label

#: fuzz cases run per property, read by benchmarks/robustness.py
CASES: collections.Counter = collections.Counter()

#: FASTVG_FUZZ_SCALE=10 runs ten times as many cases (benchmarks/robustness.py does)
SCALE = max(1, int(os.environ.get("FASTVG_FUZZ_SCALE", "1")))


def fuzz(n: int) -> settings:
    """Hypothesis settings for n cases (times SCALE), reproducible, no example database."""
    return settings(
        max_examples=n * SCALE,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
    )


X = r"(?P<x>[^\n]+?)"  # a spoken label
AX = rf"(?P<art>an?) {X}"  # with its article
_Q = [
    rf"This is {AX}\. Am I right\?",
    rf"I think this is {AX}\. Am I right\?",
    rf"I am not sure\. Is this {AX}\?",
    re.escape(DONT_KNOW),
    re.escape(WHAT_THEN),
    re.escape(TELL_ME),
    re.escape("Are you sure you want me to forget everything? Please, say yes or no."),
]  # questions
#: every reply the agent may give: SPEC 2.6's forms first, then policy.py's extra ones
REPLY_FORMS = [
    re.compile(p, re.DOTALL)
    for p in [
        rf"Please, show me more examples of {X}\.",
        rf"I am learning {X}\.",
        rf"I am updating my systems on {X}\.",
        *_Q,
        r"Great!",
        rf"I didn't know about {X}\. Please, show me more examples of it\.",
        rf"I didn't know about {X}, but I am learning about it right now\.",
        rf"{re.escape(NOT_UNDERSTOOD)} (?:{'|'.join(re.sub(r'[(][?]P<[a-z]+>', '(?:', q) for q in _Q)})",
        rf"{re.escape(NOT_UNDERSTOOD)} {re.escape(HINT)}",
        rf"{re.escape(NOT_UNDERSTOOD)} I did not ask you anything\. {re.escape(HINT)}",
        re.escape(NO_FRAME),
        re.escape(HELP_TEXT),
        r"Goodbye!",
        re.escape(NEVER_MIND),
        r"I have forgotten everything\.",
        r"OK, I will remember everything\.",
        r"I don't know anything yet, so there is nothing to forget\.",
        rf"I don't know anything about {X}\.",
        rf"I have forgotten {X}\.",
        r"There is nothing to undo\.",
        rf"OK, I have removed the last example of {X}\.",
        r"I don't know anything yet\. Show me an object and tell me what it is\.",
        r"I know: .+ \(\d+ examples?(?:, still learning)?\)\.",
        # a label refused by fastvg.memory.labels.normalise_label
        r"The label .+ holds a control or invisible character \(U\+[0-9A-F]{4,6}\); use letters, digits and spaces\.",
        r"The label .+ holds a slash; labels cannot be paths\. Use a plain name\.",
        r"The label is empty; tell me a name, for example \"This is an apple\"\.",
        r"The label is \d+ characters long; the limit is \d+\. Use a shorter name\.",
        r"The label .+ is only dots; use a real name\.",
        r"The label .+ starts with a dot; use a name that starts with a letter\.",
    ]
]
ACTION_KINDS = {"store", "forget", "forget_all", "undo", "exit"}
AWAITING = {None, "confirm", "label", "forget_all"}


def reply_form(text: str) -> re.Match | None:
    """The first reply form the text matches in full, or None."""
    for form in REPLY_FORMS:
        m = form.fullmatch(text)
        if m:
            return m
    return None


# ---------------------------------------------------------------- strategies
WORDS = [
    "apple",
    "banana",
    "desk",
    "lamp",
    "umbrella",
    "a",
    "an",
    "the",
    "this",
    "that",
    "is",
    "what",
    "not",
    "no",
    "yes",
    "forget",
    "everything",
    "it",
    "wrong",
    "i",
    "said",
    "learn",
    "remember",
    "called",
    "egg",
    "../x",
    "a/b",
    ".",
    "..",
    "_",
    "-",
    "ünïcödé",
    "مرحبا",
    "שלום",
    "🍎",
    "🦆",
    "\u202e",
    "\u200b",
    "\x00",
    "\t",
    "x" * 70,
    "Ω",
    "ß",
    "İ",
    "…",
]
TEMPLATES = [
    "this is {a} {w}",
    "This is {a} {w}.",
    "that's {a} {w}!",
    "it is called {w}",
    "what is this?",
    "What's that",
    "yes",
    "no",
    "no, it is {a} {w}",
    "nope {w}",
    "forget {w}",
    "forget about {a} {w}",
    "forget everything",
    "reset",
    "that is not what I said",
    "wrong",
    "undo",
    "what do you know?",
    "help",
    "?",
    "exit",
    "{w}",
    "{a} {w}",
    "learn this as {a} {w}",
    "this is what {a} {w} looks like",
    "remember {w}",
    "and this?",
    "yes it is",
    "no it is not",
    "this is not {a} {w}",
]


@st.composite
def utterances(draw) -> str:
    if draw(st.booleans()):
        return draw(st.text(max_size=80))
    words = draw(st.lists(st.sampled_from(WORDS) | st.text(min_size=1, max_size=12), min_size=1, max_size=4))
    tpl = draw(st.sampled_from(TEMPLATES))
    text = tpl.format(a=draw(st.sampled_from(["a", "an", "the", ""])), w=" ".join(words))
    return draw(st.sampled_from([text, text.upper(), f"  {text}  ", text + "\n", text.replace(" ", "\u00a0")]))


def _valid(label: str) -> bool:
    try:
        normalise_label(label)
    except InvalidLabelError:
        return False
    return True


_PRINTABLE = st.characters(blacklist_categories=("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"), blacklist_characters="/\\")
labels = st.sampled_from(
    ["apple", "banana", "desk_lamp", "umbrella", "egg", "ünïcödé", "🍎", "שלום", "x" * 64]
) | st.text(_PRINTABLE, min_size=1, max_size=20).filter(_valid).map(normalise_label)
counts = st.dictionaries(labels, st.integers(0, 12), max_size=6)
scores_01 = st.floats(0.0, 1.0, allow_nan=False) | st.sampled_from([0.0, 0.3, 0.5, 0.8, 1.0, 0.2999999, 0.7999999])


@st.composite
def score_vectors(draw) -> list[Prediction] | None:
    kind = draw(st.sampled_from(["none", "empty", "vector"]))
    if kind == "none":
        return None
    if kind == "empty":
        return []
    names = draw(st.lists(labels, min_size=1, max_size=8, unique=True))
    values = sorted(draw(st.lists(scores_01, min_size=len(names), max_size=len(names))), reverse=True)
    return [Prediction(n, v) for n, v in zip(names, values)]


@st.composite
def dialogue_settings(draw) -> DialogueSettings:
    a, b, c = sorted(draw(st.lists(st.floats(0.0, 1.0, allow_nan=False), min_size=3, max_size=3)))
    return draw(
        st.sampled_from(
            [DialogueSettings(), DialogueSettings(learn_threshold=draw(st.integers(1, 8)), unsure=a, likely=b, sure=c)]
        )
    )


FORGET_ALL_Q = "Are you sure you want me to forget everything? Please, say yes or no."


@st.composite
def states(draw) -> DialogueState:
    """States the policy itself can reach (a question is always the one it asked)."""
    awaiting = draw(st.sampled_from(["idle", "confirm", "label", "forget_all"]))
    if awaiting == "idle":
        return DialogueState()
    if awaiting == "forget_all":
        return DialogueState("forget_all", question=FORGET_ALL_Q)
    guess = draw(labels)
    if awaiting == "confirm":
        tier = draw(st.sampled_from(["sure", "likely", "unsure"]))
        x = with_article(guess)
        q = {
            "sure": f"This is {x}. Am I right?",
            "likely": f"I think this is {x}. Am I right?",
            "unsure": f"I am not sure. Is this {x}?",
        }[tier]
        return DialogueState("confirm", guess, tier, q)
    if draw(st.booleans()):
        return DialogueState("label", None, "unknown", DONT_KNOW)
    return DialogueState("label", guess, draw(st.sampled_from(["sure", "likely"])), WHAT_THEN)


# ---------------------------------------------------------------- properties
def check_decision(d, state: DialogueState, intent: Intent, know: Knowledge, scores, cfg: DialogueSettings) -> None:
    """Everything a decision must satisfy, whatever it was asked."""
    m = reply_form(d.text)
    assert m is not None, f"reply outside the SPEC's forms: {d.text!r} (to {intent!r} in {state!r})"
    if "art" in m.groupdict() and m.group("art"):
        assert m.group("art") == ("an" if m.group("x")[:1].lower() in "aeiou" else "a"), d.text
    assert d.state.awaiting in AWAITING
    for act in d.actions:
        assert isinstance(act, Action) and act.kind in ACTION_KINDS
        assert act.frame in ("current", "pending")
        if act.kind in ("store", "forget"):
            assert act.label is not None and normalise_label(act.label) == act.label
    stores = [a for a in d.actions if a.kind == "store"]
    assert len(stores) <= 1
    if stores and stores[0].frame == "current":
        assert know.has_frame
    if d.confidence is not None:
        assert 0.0 <= d.confidence <= 1.0
    if intent.kind == "ask" and state.awaiting not in ("forget_all", "confirm", "label") and know.has_frame and scores:
        tier = tier_of(scores[0].score, cfg)
        start = {"sure": "This is ", "likely": "I think this is ", "unsure": "I am not sure.", "unknown": DONT_KNOW}[
            tier
        ]
        assert d.text.startswith(start), (d.text, scores[0])


@fuzz(1000)
@given(st.one_of(utterances(), st.text(), st.binary().map(lambda b: b.decode("latin-1"))))
def test_parser_never_raises(text):
    CASES["parse"] += 1
    intent = parse(text)
    assert intent.kind in KINDS
    if intent.label is not None:
        assert intent.label.strip() == intent.label and intent.label
        assert intent.kind in ("teach", "no", "name", "forget")
        if intent.kind != "name":
            assert intent.label not in ("a", "an", "the")  # "This is a" names nothing
    assert parse(text) == intent  # pure


@fuzz(600)
@given(states(), utterances(), counts, st.none() | labels, st.booleans(), score_vectors(), dialogue_settings())
def test_policy_always_answers_in_a_spec_form(state, text, cnt, last, has_frame, scores, cfg):
    CASES["policy"] += 1
    intent = parse(text)
    know = Knowledge(cnt, last, has_frame)
    d = decide(state, intent, know, scores, cfg)
    check_decision(d, state, intent, know, scores, cfg)
    if intent.kind == "teach" and state.awaiting is None and has_frame and _valid(intent.label or ""):
        lbl = normalise_label(intent.label)
        (act,) = d.actions
        before = cnt.get(lbl, 0)
        assert act.label == lbl and act.retrain == (before + 1 >= cfg.learn_threshold)
        if before + 1 == cfg.learn_threshold:
            assert d.text.startswith("I am learning ")


@fuzz(150)
@given(st.lists(st.tuples(utterances(), st.booleans(), score_vectors()), min_size=1, max_size=25))
def test_conversations_stay_in_spec_forms(turns):
    """Whole conversations: the state and the counts carry over, as the agent carries them out."""
    state, cnt, last = DialogueState(), collections.Counter(), None
    cfg = DialogueSettings()
    for text, has_frame, scores in turns:
        CASES["conversation turn"] += 1
        intent = parse(text)
        know = Knowledge(dict(cnt), last, has_frame)
        d = decide(state, intent, know, scores, cfg)
        check_decision(d, state, intent, know, scores, cfg)
        for act in d.actions:
            if act.kind == "store":
                cnt[act.label] += 1
                last = act.label
            elif act.kind == "forget":
                cnt.pop(act.label, None)
            elif act.kind == "forget_all":
                cnt.clear()
            elif act.kind == "undo" and last:
                cnt[last] -= 1
                cnt = +cnt
                last = None
        state = d.state


def test_reply_forms_reject_other_text():
    """The form list is not a catch-all."""
    assert reply_form("This is an apple. Am I right?")
    assert reply_form("I am learning desk lamp.")
    for bad in (
        "",
        "Traceback (most recent call last):",
        "This is apple.",
        "I am learning.",
        "Great",
        "Sorry, I didn't understand you.",
        "KeyError: 'apple'",
    ):
        assert reply_form(bad) is None, bad
