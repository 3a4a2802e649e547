"""The tutor policy of SPEC 2.6: a pure function of (state, intent, knowledge, scores) -> decision.

All of the agent's wording lives here. The policy never touches the memory or
the model: it returns the reply text, the actions the agent must carry out
(store a frame under a label, retrain, forget, undo, exit) and the next state.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

from fastvg.config import DialogueSettings, tier_of
from fastvg.dialogue.intents import Intent, IntentKind
from fastvg.errors import InvalidLabelError
from fastvg.grounding.relations import horizontal_place, neighbour
from fastvg.grounding.types import Detection
from fastvg.memory.labels import normalise_label, spoken_label


@dataclass(frozen=True)
class Prediction:
    """One label with its confidence and the dialogue tier that confidence gets.

    score: in [0, 1]; from an agent, the memory's own estimate that the label
    is right (fastvg.fewshot.calibration). tier: "sure", "likely", "unsure" or
    "unknown", the wording the agent would use for this label ("This is",
    "I think", "I am not sure", "I don't know"), already capped for labels
    with fewer than learn_threshold examples; None: decided from the score by
    fixed bounds (config.tier_of). Interfaces that show a guess show its tier.
    """

    label: str
    score: float
    tier: str | None = None


@dataclass(frozen=True)
class Knowledge:
    """What the policy may know of the agent: examples per label, the last stored example's label,
    and whether there is a frame to talk about."""

    counts: Mapping[str, int] = field(default_factory=dict)
    last_label: str | None = None
    has_frame: bool = True


@dataclass(frozen=True)
class DialogueState:
    """Where the conversation is.

    awaiting: None, "confirm" (after "... Am I right?" / "Is this ...?"),
    "label" (after "What is this, then?" or "I don't know ... tell me"),
    or "forget_all" (after the confirmation question).
    guess / tier: the label and tier of the last answer; question: its text, repeated when not understood.
    """

    awaiting: str | None = None
    guess: str | None = None
    tier: str | None = None
    question: str = ""


#: What the policy can ask the agent to do (Action.kind).
ActionKind = Literal["store", "forget", "forget_all", "undo", "exit"]
#: What the agent reports it did (Reply.actions): the actions, and "retrain" when the head was updated.
DoneKind = Literal["store", "forget", "forget_all", "undo", "exit", "retrain"]
#: Which frame a store action means: the one of this utterance, or the one kept from the last question.
FrameRef = Literal["current", "pending"]


@dataclass(frozen=True)
class Action:
    """Something the agent must do. kind: store (label, frame "current" or "pending", retrain),
    forget (label), forget_all, undo, exit."""

    kind: ActionKind
    label: str | None = None
    frame: FrameRef = "current"
    retrain: bool = False


@dataclass(frozen=True)
class Decision:
    """The policy's answer: reply text, actions, next state, and the label/confidence it is about."""

    text: str
    actions: tuple[Action, ...]
    state: DialogueState
    intent: IntentKind
    label: str | None = None
    confidence: float | None = None


def article(label: str) -> str:
    """ "a" or "an" before a spoken label, by its first letter ("an apple", "a banana")."""
    word = spoken_label(label).strip()
    return "an" if word[:1].lower() in "aeiou" else "a"


def with_article(label: str) -> str:
    """The spoken label with its article: "an apple", "a desk lamp"."""
    return f"{article(label)} {spoken_label(label)}"


HELP_TEXT = (
    'You can say: "This is a/an X." (teach me what I see), "What is this?", '
    '"yes" / "no" (after my answer), "forget X", "forget everything", '
    '"that is not what I said" or "wrong" (undo the last example), '
    '"what do you know?", "help" and "exit".'
)
NOT_UNDERSTOOD = "Sorry, I didn't understand you."
HINT = 'Try "This is a/an X." or "What is this?" (say "help" for more).'
NO_FRAME = "I can't see anything. Show me the object first."
DONT_KNOW = "I don't know what this is. Please, tell me."
WHAT_THEN = "What is this, then?"
TELL_ME = 'Please, tell me its name: say "This is a/an X."'
NEVER_MIND = "OK, never mind. Show me something else when you like."


def _answer(tier: str, label: str) -> str:
    """The answer to "What is this?": the tier's guess (guess_text) with its question, or DONT_KNOW."""
    if tier in ("sure", "likely"):
        return f"{guess_text(tier, label)} Am I right?"
    if tier == "unsure":
        return guess_text(tier, label)
    return DONT_KNOW


def tier_words(tier: str | None) -> str:
    """How an interface shows a guess of this tier beside the label (the chat's wording, short)."""
    return {"sure": "This is", "likely": "I think", "unsure": "Not sure"}.get(tier or "unknown", "I don't know")


def _teach_reply(label: str, count_after: int, threshold: int) -> str:
    x = spoken_label(label)
    if count_after < threshold:
        return f"Please, show me more examples of {x}."
    if count_after == threshold:
        return f"I am learning {x}."
    return f"I am updating my systems on {x}."


def _correction_reply(label: str, count_before: int, threshold: int) -> str:
    x = spoken_label(label)
    if count_before >= threshold:
        return f"I am updating my systems on {x}."
    if count_before + 1 < threshold:
        return f"I didn't know about {x}. Please, show me more examples of it."
    return f"I didn't know about {x}, but I am learning about it right now."


def _store(label: str, frame: FrameRef, count_before: int, threshold: int) -> Action:
    return Action("store", label=label, frame=frame, retrain=count_before + 1 >= threshold)


def _intent_label(intent: Intent, state: DialogueState) -> tuple[str | None, Decision | None]:
    """The intent's label as stored (None when it names none), or the reply refusing a name that cannot be one."""
    if intent.label is None:
        return None, None
    try:
        return normalise_label(intent.label), None
    except InvalidLabelError as exc:
        return None, Decision(f"{exc}", (), state, intent.kind)


def decide(
    state: DialogueState,
    intent: Intent,
    knowledge: Knowledge,
    scores: Sequence[Prediction] | None = None,
    settings: DialogueSettings = DialogueSettings(),
) -> Decision:
    """The reply to one intent. scores: the current frame's predictions, best first (for "ask")."""
    kind = intent.kind
    label, refusal = _intent_label(intent, state)
    if refusal is not None:
        return refusal
    counts = knowledge.counts
    k = settings.learn_threshold
    idle = DialogueState()

    def said(
        text: str,
        actions: tuple[Action, ...] = (),
        new: DialogueState = idle,
        about: str | None = None,
        conf: float | None = None,
    ) -> Decision:
        return Decision(text, actions, new, kind, about, conf)

    def correction(lbl: str) -> Decision:
        before = counts.get(lbl, 0)
        return said(_correction_reply(lbl, before, k), (_store(lbl, "pending", before, k),), about=lbl)

    # -- answers to a pending question come first
    if state.awaiting == "forget_all":
        if kind == "yes":
            return said("I have forgotten everything.", (Action("forget_all"),))
        if kind == "no":
            return said("OK, I will remember everything.")
        return said(f"{NOT_UNDERSTOOD} {state.question}", new=state)

    if state.awaiting == "confirm" and state.guess is not None:
        guess = state.guess
        if kind == "yes" or (kind in ("teach", "name") and label == guess):
            before = counts.get(guess, 0)
            if state.tier in ("sure", "likely"):
                return said("Great!", (Action("store", guess, "pending", retrain=False),), about=guess)
            return said(_teach_reply(guess, before + 1, k), (_store(guess, "pending", before, k),), about=guess)
        if kind == "no" and label is None:
            return said(WHAT_THEN, new=DialogueState("label", guess, state.tier, WHAT_THEN))
        if kind in ("no", "teach") and label is not None:
            return correction(label)
        if kind in ("unknown", "name"):
            return said(f"{NOT_UNDERSTOOD} {state.question}", new=state)

    if state.awaiting == "label":
        if kind in ("teach", "name", "no") and label is not None:
            return correction(label)
        if kind == "yes":  # "yes" to "tell me": yes, I will; so ask for the name itself
            return said(TELL_ME, new=DialogueState("label", state.guess, state.tier, TELL_ME))
        if kind == "no":  # the tutor does not want to tell: drop the frame
            return said(NEVER_MIND)
        if kind == "unknown":
            return said(f"{NOT_UNDERSTOOD} {state.question}", new=state)

    # -- a new turn
    if kind == "teach" and label is not None:
        if not knowledge.has_frame:
            return said(NO_FRAME)
        before = counts.get(label, 0)
        return said(_teach_reply(label, before + 1, k), (_store(label, "current", before, k),), about=label)
    if kind == "ask":
        if not knowledge.has_frame:
            return said(NO_FRAME)
        if not scores:
            return said(DONT_KNOW, new=DialogueState("label", None, "unknown", DONT_KNOW), conf=0.0)
        best = scores[0]
        tier = best.tier or tier_of(best.score, settings)
        text = _answer(tier, best.label)
        awaiting = "label" if tier == "unknown" else "confirm"
        return said(text, new=DialogueState(awaiting, best.label, tier, text), about=best.label, conf=best.score)
    if kind == "forget" and label is not None:
        if counts.get(label, 0) == 0:
            return said(f"I don't know anything about {spoken_label(label)}.", about=label)
        return said(f"I have forgotten {spoken_label(label)}.", (Action("forget", label),), about=label)
    if kind == "forget_all":
        if not counts:
            return said("I don't know anything yet, so there is nothing to forget.")
        q = "Are you sure you want me to forget everything? Please, say yes or no."
        return said(q, new=DialogueState("forget_all", question=q))
    if kind == "undo":
        if knowledge.last_label is None:
            return said("There is nothing to undo.")
        last = knowledge.last_label
        return said(
            f"OK, I have removed the last example of {spoken_label(last)}.", (Action("undo", last),), about=last
        )
    if kind == "list":
        return said(describe_knowledge(counts, k))
    if kind == "help":
        return said(HELP_TEXT, new=state)
    if kind == "exit":
        return said("Goodbye!", (Action("exit"),))
    if kind in ("yes", "no"):
        return said(f"{NOT_UNDERSTOOD} I did not ask you anything. {HINT}")
    return said(f"{NOT_UNDERSTOOD} {HINT}")


def describe_knowledge(counts: Mapping[str, int], threshold: int) -> str:
    """ "I know: apple (5 examples), pen (2 examples, still learning)." """
    if not counts:
        return "I don't know anything yet. Show me an object and tell me what it is."
    parts = []
    for lbl, n in sorted(counts.items()):
        ex = "example" if n == 1 else "examples"
        parts.append(f"{spoken_label(lbl)} ({n} {ex}{'' if n >= threshold else ', still learning'})")
    return "I know: " + ", ".join(parts) + "."


# ---------------------------------------------------------------- the scene (grounding)
#: Intent kinds about the whole scene rather than "this": answered by decide_scene from the detections.
SCENE_KINDS = ("where", "see", "is_there", "left_of", "right_of")
SEE_NOTHING = "I don't see anything I know."
#: The tiers, worst first.
TIERS = ("unknown", "unsure", "likely", "sure")


def _place_words(place: str) -> str:
    return "in the middle" if place == "middle" else f"on the {place}"


def _join(items: Sequence[str]) -> str:
    """ "a", "a and b", "a, b and c"."""
    items = list(items)
    if len(items) <= 1:
        return "".join(items)
    return ", ".join(items[:-1]) + " and " + items[-1]


def _hedged(tier: str, claim: str) -> str:
    """A claim about the scene said with the tier's confidence: "The cup is ...", "I think the cup is ..."."""
    if tier == "sure":
        return claim[0].upper() + claim[1:] + "."
    if tier == "likely":
        return f"I think {claim}."
    return f"I am not sure, but {claim.replace(' is ', ' may be ', 1)}."


def _unknown_label(label: str) -> str:
    x = with_article(label)
    return f'I don\'t know what {x} looks like yet. Show me one and say "This is {x}."'


def decide_scene(
    state: DialogueState,
    intent: Intent,
    knowledge: Knowledge,
    detections: Sequence[Detection],
    width: int,
    settings: DialogueSettings = DialogueSettings(),
) -> Decision:
    """The reply to a question about the scene, from the objects found in the frame (best first).

    detections: fastvg.grounding.Detection (label, score, box), as agent.detect
    returns them; width: the frame's width in pixels (for left / middle / right).
    The dialogue's state is kept: a question about the scene neither answers
    nor cancels a pending one.
    """
    kind = intent.kind
    label, refusal = _intent_label(intent, state)
    if refusal is not None:
        return refusal

    def said(text: str, about: str | None = None, conf: float | None = None) -> Decision:
        return Decision(text, (), state, kind, about, conf)

    if not knowledge.has_frame:
        return said(NO_FRAME)
    found = list(detections)
    if kind == "see":
        if not found:
            return said(SEE_NOTHING)
        tiers: dict[str, list[str]] = {"sure": [], "likely": [], "unsure": []}
        for d in found:
            tier = d.tier or tier_of(d.score, settings)
            if tier in tiers:
                tiers[tier].append(with_article(d.label))
        parts = []
        if tiers["sure"]:
            parts.append("I see " + _join(tiers["sure"]))
        if tiers["likely"]:
            parts.append(("and I think " if parts else "I think I see ") + _join(tiers["likely"]))
        if tiers["unsure"]:
            parts.append(("and maybe " if parts else "I am not sure, but I may see ") + _join(tiers["unsure"]))
        if not parts:
            return said(SEE_NOTHING)
        best = found[0]
        return said(", ".join(parts) + ".", best.label, best.score)
    if label is None:
        return said(f"{NOT_UNDERSTOOD} {HINT}")
    if not knowledge.counts.get(label, 0):
        # a label still learning (1 to 4 examples) is looked for like the others: its detections come
        # capped at "unsure", as its recognition does, so the answer is hedged, not "I don't know it"
        return said(_unknown_label(label), about=label)
    anchor = next((d for d in found if d.label == label), None)
    x = spoken_label(label)
    if anchor is None:
        text = f"I can't see {with_article(label)}."
        if kind == "is_there":
            text = f"No, {text}"
        return said(text, about=label, conf=0.0)
    tier = anchor.tier or tier_of(anchor.score, settings)
    place = _place_words(horizontal_place(anchor, width))
    if kind == "where":
        return said(_hedged(tier, f"the {x} is {place}"), label, anchor.score)
    if kind == "is_there":
        there = f"there is {with_article(label)} {place}"
        text = {"sure": f"Yes, {there}.", "likely": f"I think so: {there}."}.get(
            tier, f"I am not sure. {there.replace('there is', 'There may be', 1)}."
        )
        return said(text, label, anchor.score)
    side = "left" if kind == "left_of" else "right"
    other = neighbour(anchor, found, side)
    if other is None:
        return said(f"I can't see anything {side} of the {x}.", about=label, conf=anchor.score)
    weakest = min((anchor, other), key=lambda d: TIERS.index(d.tier or tier_of(d.score, settings)))
    claim = f"the {spoken_label(other.label)} is {side} of the {x}"
    return said(_hedged(weakest.tier or tier_of(weakest.score, settings), claim), other.label, other.score)


def guess_text(tier: str, label: str) -> str:
    """The live guess of a frame in the chat's words, without its question (the page's overlay says it)."""
    x = with_article(label)
    if tier == "sure":
        return f"This is {x}."
    if tier == "likely":
        return f"I think this is {x}."
    if tier == "unsure":
        return f"I am not sure. Is this {x}?"
    return "I don't know what this is."
