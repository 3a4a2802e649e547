"""The Agent: one encoder, one memory, one classifier head and the dialogue policy, tied together.

It carries out what the policy decides (store the frame under a label, retrain,
forget, undo). It never prints and never reads stdin: interfaces do that.

    from fastvg import Agent
    with Agent.open("/tmp/m") as agent:
        agent.respond("This is an apple.", frame)
        agent.recognise(frame)          # [Prediction("apple", 0.93), ...]
"""
from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np

from fastvg.config import Settings, default_memory_dir
from fastvg.dialogue.intents import Intent, parse
from fastvg.dialogue.policy import Action, DialogueState, Knowledge, Prediction, decide
from fastvg.errors import FastvgError
from fastvg.fewshot.base import Head, create_head
from fastvg.memory.labels import normalise_label
from fastvg.memory.store import Example, Memory
from fastvg.vision.encoders import Encoder, load_encoder
from fastvg.vision.preprocess import image_hash, validate_frame

log = logging.getLogger(__name__)

T = TypeVar("T")


@dataclass(frozen=True)
class Reply:
    """What the agent said and did.

    text: the reply; intent: the utterance's intent kind; label / confidence:
    what the reply is about; actions: what was done ("store", "retrain",
    "forget", "forget_all", "undo", "exit"); predictions: scores of the frame
    when it was recognised; example: the stored example, if one was stored.
    """

    text: str
    intent: str
    label: str | None = None
    confidence: float | None = None
    actions: tuple[str, ...] = ()
    predictions: tuple[Prediction, ...] = ()
    example: Example | None = None
    done: bool = False

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form, as the HTTP API returns it."""
        return {"text": self.text, "intent": self.intent, "label": self.label, "confidence": self.confidence,
                "actions": list(self.actions),
                "predictions": [{"label": p.label, "score": p.score} for p in self.predictions],
                "example": self.example.as_dict() if self.example else None, "done": self.done}


@dataclass
class _Frame:
    pixels: np.ndarray
    sha256: str
    features: np.ndarray
    source: str = "camera"


@dataclass
class Conversation:
    """One tutor's side of the dialogue: where it stands and the frame a pending question is about.

    The agent has one of its own (``respond`` without a conversation); an
    interface that talks to several people at once over one memory (the web
    page: one per browser tab) keeps one per person, so a question asked in
    one tab is never answered from another.
    """

    state: DialogueState = field(default_factory=DialogueState)
    pending: _Frame | None = None


@dataclass(frozen=True)
class RemovedExample:
    """An example as it was before it was removed, enough to put it back (see Agent.restore)."""

    label: str
    pixels: np.ndarray
    source: str
    features: np.ndarray | None = None


@dataclass
class _Model:
    head: Head | None
    labels: tuple[str, ...] = ()
    trained_at: float = field(default_factory=time.time)


class _Support:
    """The agent's in-memory copy of every stored example's features, rows in store order.

    Loaded from the memory in bulk once, then kept in step with what the agent
    stores and deletes, so learning never reads SQLite. ``pending`` lists the
    rows the head has not seen yet (labels not yet learned, or frames stored
    without a retrain, such as after "yes").
    """

    def __init__(self, dim: int) -> None:
        self._x = np.empty((64, dim), dtype=np.float32)
        self.n = 0
        self.labels: list[str] = []
        self.ids: list[int] = []
        self.pending: list[int] = []

    @classmethod
    def load(cls, memory: Memory, encoder: Encoder) -> "_Support":
        """Every example's features for this encoder, in one bulk read (computed only where missing)."""
        x, labels, ids = memory.feature_matrix(encoder)
        sup = cls(encoder.dim)
        sup.n, sup.labels, sup.ids = len(labels), list(labels), list(ids)
        sup._x = np.empty((sup.n + max(64, sup.n // 4), encoder.dim), dtype=np.float32)
        sup._x[:sup.n] = x
        sup.pending = list(range(sup.n))
        return sup

    @property
    def x(self) -> np.ndarray:
        """Features (n, dim) of the rows, a view."""
        return self._x[:self.n]

    def append(self, example_id: int, label: str, vector: np.ndarray) -> None:
        """Add one stored example (amortised O(dim): the buffer grows by half when full)."""
        if self.n == self._x.shape[0]:
            grown = np.empty((self._x.shape[0] * 3 // 2 + 64, self._x.shape[1]), dtype=np.float32)
            grown[:self.n] = self._x[:self.n]
            self._x = grown
        self._x[self.n] = vector
        self.labels.append(label)
        self.ids.append(example_id)
        self.pending.append(self.n)
        self.n += 1

    def keep(self, mask: np.ndarray) -> None:
        """Keep only the rows where mask is True (after forget / undo); every row becomes pending."""
        idx = np.flatnonzero(mask)
        self._x = np.concatenate([self._x[idx], np.empty((64, self._x.shape[1]), dtype=np.float32)])
        self.labels = [self.labels[i] for i in idx]
        self.ids = [self.ids[i] for i in idx]
        self.n = len(idx)
        self.pending = list(range(self.n))

    def rows_of(self, labels: set[str]) -> np.ndarray:
        """Boolean mask of the rows whose label is in labels."""
        return np.fromiter((lbl in labels for lbl in self.labels), dtype=bool, count=self.n)


class Agent:
    """A tutor-taught visual agent over one memory directory."""

    def __init__(self, memory: Memory, encoder: Encoder, settings: Settings) -> None:
        self.memory = memory
        self.encoder = encoder
        self.settings = settings
        self.conversation = Conversation()
        self._mutex = threading.RLock()  # mutations are serialised; recognition reads self._model
        self._recent: OrderedDict[str, np.ndarray] = OrderedDict()  # features of the last frames seen
        self._recent_lock = threading.Lock()
        self._head_lock = threading.Lock()  # held while a head is updated in place or used to predict
        self._model = _Model(None)
        self._support = _Support(encoder.dim)
        self.retrain()

    @classmethod
    def open(cls, memory_dir: str | Path | None = None, encoder: str | Encoder = "efficientnet-lite0",
             head: str | None = None, settings: Settings | None = None) -> "Agent":
        """Open the agent of a memory directory (default: $FASTVG_MEMORY or the per-user data dir)."""
        settings = settings or Settings()
        if head is not None:
            settings = Settings(encoder=settings.encoder, head=head, dialogue=settings.dialogue, seed=settings.seed)
        enc = encoder if not isinstance(encoder, str) else load_encoder(encoder)
        if not isinstance(encoder, str) or encoder != settings.encoder:
            settings = Settings(encoder=enc.name, head=settings.head, dialogue=settings.dialogue, seed=settings.seed)
        create_head(settings.head)  # fail on a bad head name before the memory is locked
        memory = Memory.open(memory_dir if memory_dir is not None else default_memory_dir())
        try:
            return cls(memory, enc, settings)
        except BaseException:
            memory.close()
            raise

    def close(self) -> None:
        """Release the memory."""
        self.memory.close()

    def __enter__(self) -> "Agent":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------ knowledge
    def known_labels(self) -> dict[str, int]:
        """Every label with its number of examples."""
        return self.memory.labels()

    def learned_labels(self) -> list[str]:
        """Labels with at least learn_threshold examples: the ones the classifier knows."""
        k = self.settings.dialogue.learn_threshold
        return [lbl for lbl, n in self.memory.labels().items() if n >= k]

    def retrain(self) -> float:
        """Reload every example's features from the memory and fit the head on the learned labels from scratch.

        Call it after changing ``agent.memory`` directly; the agent's own
        actions update the model incrementally. Returns the seconds it took.
        """
        t0 = time.perf_counter()
        with self._mutex:
            self._support = _Support.load(self.memory, self.encoder)
            self._refit()
        took = time.perf_counter() - t0
        log.info("retrained on %d labels in %.3f s", len(self._model.labels), took)
        return took

    def _refit(self) -> None:
        """Fit a new head on the in-memory features of the learned labels (no disk reads)."""
        learned = self.learned_labels()
        sup = self._support
        if not learned:
            self._model = _Model(None)
            sup.pending = list(range(sup.n))
            return
        mask = sup.rows_of(set(learned))
        head = create_head(self.settings.head, seed=self.settings.seed)
        if mask.all():  # the usual case: no copy of a matrix that may hold 50,000 rows
            head.fit(sup.x, list(sup.labels))
        else:
            head.fit(sup.x[mask], [lbl for lbl, m in zip(sup.labels, mask) if m])
        sup.pending = np.flatnonzero(~mask).tolist()
        self._model = _Model(head, tuple(learned))

    def _update_model(self) -> None:
        """Bring the head up to date with the rows it has not seen: partial_fit when the head has it, else refit.

        partial_fit changes the head in place under the head lock, so a
        recognition in another thread waits for it (milliseconds) and never sees
        a half-updated head; a refit builds a new head and swaps it in whole.
        """
        model, sup = self._model, self._support
        if model.head is None or not hasattr(model.head, "partial_fit"):
            self._refit()
            return
        learned = self.learned_labels()
        known = set(learned)
        ready = [i for i in sup.pending if sup.labels[i] in known]
        if ready:
            with self._head_lock:
                model.head.partial_fit(sup.x[ready], [sup.labels[i] for i in ready])  # type: ignore[attr-defined]
            model = _Model(model.head, tuple(learned))
            waiting = set(ready)
            sup.pending = [i for i in sup.pending if i not in waiting]
        self._model = model

    # ------------------------------------------------------------ seeing
    def _see(self, frame: np.ndarray, source: str = "camera") -> _Frame:
        pixels = validate_frame(frame)
        digest = image_hash(pixels)
        with self._recent_lock:
            feats = self._recent.get(digest)
        if feats is None:
            feats = self.encoder.encode([pixels])[0]
            with self._recent_lock:
                self._recent[digest] = feats
                while len(self._recent) > 64:
                    self._recent.popitem(last=False)
        return _Frame(pixels, digest, feats, source)

    def _scores(self, seen: _Frame, top: int | None = None) -> list[Prediction]:
        model = self._model
        if model.head is None:
            return []
        with self._head_lock:
            proba = model.head.predict_proba(seen.features[None, :])[0]
            classes = model.head.classes_
        if top is not None and top < proba.shape[0]:
            # the top labels only: no sort or Prediction objects for 10,000 labels
            best = np.argpartition(-proba, top - 1)[:top] if top > 0 else np.empty(0, dtype=np.int64)
            order = best[np.lexsort((best, -proba[best]))]
        else:
            order = np.argsort(-proba, kind="stable")
        return [Prediction(str(classes[i]), float(proba[i])) for i in order]

    def recognise(self, frame: np.ndarray, top: int | None = None) -> list[Prediction]:
        """Every learned label with its confidence for this frame, best first (empty when none is learned).

        top: only the best that many (the same first entries, cheaper with many labels).
        """
        return self._scores(self._see(frame), top)

    # ------------------------------------------------------------ talking
    @property
    def state(self) -> DialogueState:
        """Where the agent's own conversation stands."""
        return self.conversation.state

    @state.setter
    def state(self, value: DialogueState) -> None:
        self.conversation.state = value

    def respond(self, text: str, frame: np.ndarray | None = None, source: str = "camera",
                conversation: Conversation | None = None) -> Reply:
        """Answer one utterance about the frame in front of the camera (None when there is none).

        conversation: whose dialogue this is (default: the agent's own); the memory is shared by all.
        A frame that cannot be used (empty, wrong type, too small) raises InvalidImageError;
        interfaces show its message.
        """
        return self._respond(parse(text), frame, source, keep_state=False, conversation=conversation)

    def _respond(self, intent: Intent, frame: np.ndarray | None, source: str, keep_state: bool,
                 conversation: Conversation | None = None) -> Reply:
        conv = conversation if conversation is not None else self.conversation
        with self._mutex:
            state = DialogueState() if keep_state else conv.state
            seen = self._see(frame, source) if frame is not None and intent.kind in ("teach", "ask") else None
            scores = self._scores(seen) if (seen is not None and intent.kind == "ask") else None
            last = self.memory.last_example()
            knowledge = Knowledge(counts=self.memory.labels(), last_label=last.label if last else None,
                                  has_frame=seen is not None)
            decision = decide(state, intent, knowledge, scores, self.settings.dialogue)
            done, stored = self._carry_out(decision.actions, seen, conv.pending)
            if not keep_state:
                if intent.kind == "ask" and seen is not None:
                    conv.pending = seen
                elif decision.state.awaiting not in ("confirm", "label"):
                    conv.pending = None
                conv.state = decision.state
            return Reply(decision.text, decision.intent, decision.label, decision.confidence, tuple(done),
                         tuple(scores or ()), stored, done=any(a.kind == "exit" for a in decision.actions))

    def _carry_out(self, actions: tuple[Action, ...], seen: _Frame | None,
                   pending: _Frame | None = None) -> tuple[list[str], Example | None]:
        done: list[str] = []
        stored: Example | None = None
        retrain = refit = False
        for act in actions:
            if act.kind == "store":
                frame = pending if act.frame == "pending" else seen
                if frame is None:
                    raise FastvgError("There is no frame to store; show the object and say it again.")
                stored = self.memory.add(frame.pixels, act.label or "", source=frame.source,
                                         features={self.encoder.name: frame.features})
                self._support.append(stored.id, stored.label, frame.features)
                done.append("store")
                retrain = retrain or act.retrain
            elif act.kind == "forget" and act.label:
                self.memory.forget(act.label)
                self._drop_label(act.label)
                done.append("forget")
                retrain = refit = True
            elif act.kind == "forget_all":
                self.memory.forget_all()
                self._support.keep(np.zeros(self._support.n, dtype=bool))
                done.append("forget_all")
                retrain = refit = True
            elif act.kind == "undo":
                last = self.memory.last_example()
                if last is not None:
                    self.memory.remove(last.id)
                    self._support.keep(np.array([i != last.id for i in self._support.ids], dtype=bool))
                    done.append("undo")
                    retrain = refit = True
            elif act.kind == "exit":
                done.append("exit")
        if retrain:
            if refit:
                self._refit()
            else:
                self._update_model()
            done.append("retrain")
        return done, stored

    def _drop_label(self, label: str) -> None:
        """Remove a forgotten label's rows from the in-memory features."""
        gone = normalise_label(label)
        self._support.keep(np.array([lbl != gone for lbl in self._support.labels], dtype=bool))

    # ------------------------------------------------------------ direct API
    def learn(self, label: str, frame: np.ndarray, source: str = "api") -> Reply:
        """Store a frame under a label, as "This is a/an X." would, without touching the conversation's state."""
        return self._respond(Intent("teach", label=normalise_label(label)), frame, source, keep_state=True)

    def forget(self, label: str) -> int:
        """Forget every example of a label; returns how many were removed."""
        with self._mutex:
            n = self.memory.forget(label)
            self._drop_label(label)
            self._refit()
            return n

    # ------------------------------------------------------------ putting removed examples back
    def removed_copies(self, examples: list[Example]) -> list[RemovedExample]:
        """What restore() needs to put these stored examples back once they are removed: call it before."""
        with self._mutex:
            wanted = {e.id for e in examples}
            rows = {i: r for r, i in enumerate(self._support.ids) if i in wanted}
            out = []
            for e in examples:
                r = rows.get(e.id)
                feats = self._support.x[r].copy() if r is not None else None
                out.append(RemovedExample(e.label, self.memory.load_image(e), e.source, feats))
            return out

    def restore(self, removed: list[RemovedExample]) -> list[Example]:
        """Store removed examples again (an undo of forget or remove) and retrain; returns the new rows.

        Their features are reused when known (no encoder run), so putting back a
        forgotten label costs what storing its images does.
        """
        with self._mutex:
            stored = []
            for item in removed:
                feats = item.features if item.features is not None else self.encoder.encode([item.pixels])[0]
                ex = self.memory.add(item.pixels, item.label, source=item.source,
                                     features={self.encoder.name: feats})
                self._support.append(ex.id, ex.label, feats)
                stored.append(ex)
            if stored:
                self._refit()
            return stored

    # ------------------------------------------------------------ reading the model (an export)
    def read_head(self, read: Callable[[Head], T]) -> T | None:
        """read(head) on the fitted head while no mutation or update can change it (None before any label is
        learned). read must not keep or change the head: copy what it needs (fastvg.export does)."""
        with self._mutex, self._head_lock:
            head = self._model.head
            return None if head is None else read(head)
