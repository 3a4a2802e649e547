"""The Agent: one encoder, one memory, one classifier head and the dialogue policy, tied together.

It carries out what the policy decides (store the frame under a label, retrain,
forget, undo). It never prints and never reads stdin: interfaces do that.

    from fastvg import Agent
    with Agent.open("/tmp/m") as agent:
        agent.respond("This is an apple.", frame)
        agent.recognise(frame)          # [Prediction("apple", 0.93, "sure"), ...]
"""
from __future__ import annotations

import logging
import threading
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fastvg.config import Settings, capped_tier, default_memory_dir, tier_of
from fastvg.dialogue.intents import Intent, parse
from fastvg.dialogue.policy import Action, DialogueState, Knowledge, Prediction, decide
from fastvg.errors import FastvgError
from fastvg.fewshot.base import Head, create_head
from fastvg.fewshot.calibration import PRIOR, ConfidenceModel, fit_confidence
from fastvg.memory.labels import normalise_label
from fastvg.memory.store import Example, Memory
from fastvg.vision.encoders import Encoder, load_encoder
from fastvg.vision.preprocess import image_hash, validate_frame

log = logging.getLogger(__name__)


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
class _Model:
    head: Head | None
    labels: tuple[str, ...] = ()
    trained_at: float = field(default_factory=time.time)
    #: what the head's scores mean in this memory (fitted with the head), and examples per label (tier cap)
    confidence: ConfidenceModel = PRIOR
    counts: dict[str, int] = field(default_factory=dict)


class _Support:
    """The agent's in-memory copy of every stored example's features, rows in store order.

    Loaded from the memory in bulk once, then kept in step with what the agent
    stores and deletes, so learning never reads SQLite. ``pending`` lists the
    rows the head has not seen yet (stored since the last update of the head).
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
        self.state = DialogueState()
        self._pending: _Frame | None = None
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
        """Reload every example's features from the memory and fit the head on every label from scratch.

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
        """Fit a new head on the in-memory features of every label (no disk reads), and its confidence model.

        Labels with fewer than learn_threshold examples take part too (early
        recognition); their answers are capped at "I am not sure" (_scores).
        """
        sup = self._support
        if sup.n == 0:
            self._model = _Model(None)
            sup.pending = []
            return
        head = create_head(self.settings.head, seed=self.settings.seed)
        head.fit(sup.x, list(sup.labels))
        sup.pending = []
        counts = dict(Counter(sup.labels))
        self._model = _Model(head, tuple(sorted(counts)), confidence=self._calibrate(), counts=counts)

    def _calibrate(self) -> ConfidenceModel:
        """The memory's confidence model, fitted on its own examples (bounded cost, see fewshot.calibration)."""
        if not self.settings.dialogue.calibrated:
            return PRIOR
        sup = self._support
        return fit_confidence(lambda: create_head(self.settings.head, seed=self.settings.seed), sup.x,
                              sup.labels, self.settings.dialogue, seed=self.settings.seed)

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
        ready = list(sup.pending)
        if ready:
            with self._head_lock:
                model.head.partial_fit(sup.x[ready], [sup.labels[i] for i in ready])  # type: ignore[attr-defined]
            counts = dict(model.counts)
            for i in ready:
                counts[sup.labels[i]] = counts.get(sup.labels[i], 0) + 1
            model = _Model(model.head, tuple(sorted(counts)), confidence=self._calibrate(), counts=counts)
            sup.pending = []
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
            proba = model.head.predict_proba(seen.features[None, :])
            classes = model.head.classes_
        calibrated = self.settings.dialogue.calibrated
        conf = model.confidence.confidence(proba)[0] if calibrated else proba[0]
        proba = proba[0]
        if top is not None and top < proba.shape[0]:
            # the top labels only: no sort or Prediction objects for 10,000 labels
            best = np.argpartition(-proba, top - 1)[:top] if top > 0 else np.empty(0, dtype=np.int64)
            order = best[np.lexsort((best, -proba[best]))]
        else:
            order = np.argsort(-proba, kind="stable")
        out = []
        for i in order:
            label, c = str(classes[i]), float(conf[i])
            tier = model.confidence.tier(c) if calibrated else tier_of(c, self.settings.dialogue)
            out.append(Prediction(label, c, capped_tier(tier, model.counts.get(label, 0), self.settings.dialogue)))
        return out

    def recognise(self, frame: np.ndarray, top: int | None = None) -> list[Prediction]:
        """Every label with its confidence and tier for this frame, best first (empty when nothing is taught).

        score: the memory's estimate that the label is right; tier: the wording
        the dialogue would use ("sure", "likely", "unsure", "unknown"; labels
        still learning are at most "unsure"): what an overlay or a robot topic
        should show. top: only the best that many (the same first entries,
        cheaper with many labels).
        """
        return self._scores(self._see(frame), top)

    # ------------------------------------------------------------ talking
    def respond(self, text: str, frame: np.ndarray | None = None, source: str = "camera") -> Reply:
        """Answer one utterance about the frame in front of the camera (None when there is none).

        A frame that cannot be used (empty, wrong type, too small) raises InvalidImageError;
        interfaces show its message.
        """
        return self._respond(parse(text), frame, source, keep_state=False)

    def _respond(self, intent: Intent, frame: np.ndarray | None, source: str, keep_state: bool) -> Reply:
        with self._mutex:
            state = DialogueState() if keep_state else self.state
            seen = self._see(frame, source) if frame is not None and intent.kind in ("teach", "ask") else None
            scores = self._scores(seen) if (seen is not None and intent.kind == "ask") else None
            last = self.memory.last_example()
            knowledge = Knowledge(counts=self.memory.labels(), last_label=last.label if last else None,
                                  has_frame=seen is not None)
            decision = decide(state, intent, knowledge, scores, self.settings.dialogue)
            done, stored = self._carry_out(decision.actions, seen)
            if not keep_state:
                if intent.kind == "ask" and seen is not None:
                    self._pending = seen
                elif decision.state.awaiting not in ("confirm", "label"):
                    self._pending = None
                self.state = decision.state
            return Reply(decision.text, decision.intent, decision.label, decision.confidence, tuple(done),
                         tuple(scores or ()), stored, done=any(a.kind == "exit" for a in decision.actions))

    def _carry_out(self, actions: tuple[Action, ...], seen: _Frame | None) -> tuple[list[str], Example | None]:
        done: list[str] = []
        stored: Example | None = None
        retrain = refit = False
        for act in actions:
            if act.kind == "store":
                frame = self._pending if act.frame == "pending" else seen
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
        if retrain or stored is not None:  # every stored frame joins the head: labels are recognised early
            if refit:
                self._refit()
            else:
                self._update_model()
        if retrain:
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
