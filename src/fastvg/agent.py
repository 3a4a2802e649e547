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
from dataclasses import dataclass, field
from pathlib import Path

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
        self._model = _Model(None)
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
        """Fit the head on every example of the learned labels; returns the seconds it took."""
        t0 = time.perf_counter()
        with self._mutex:
            learned = self.learned_labels()
            if not learned:
                self._model = _Model(None)
                return 0.0
            x, labels, _ = self.memory.feature_matrix(self.encoder, learned)
            head = create_head(self.settings.head, seed=self.settings.seed)
            head.fit(x, labels)
            self._model = _Model(head, tuple(learned))
        took = time.perf_counter() - t0
        log.info("retrained on %d labels in %.3f s", len(learned), took)
        return took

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

    def _scores(self, seen: _Frame) -> list[Prediction]:
        model = self._model
        if model.head is None:
            return []
        proba = model.head.predict_proba(seen.features[None, :])[0]
        order = np.argsort(-proba, kind="stable")
        return [Prediction(str(model.head.classes_[i]), float(proba[i])) for i in order]

    def recognise(self, frame: np.ndarray) -> list[Prediction]:
        """Every learned label with its confidence for this frame, best first (empty when none is learned)."""
        return self._scores(self._see(frame))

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
        retrain = False
        for act in actions:
            if act.kind == "store":
                frame = self._pending if act.frame == "pending" else seen
                if frame is None:
                    raise FastvgError("There is no frame to store; show the object and say it again.")
                stored = self.memory.add(frame.pixels, act.label or "", source=frame.source,
                                         features={self.encoder.name: frame.features})
                done.append("store")
                retrain = retrain or act.retrain
            elif act.kind == "forget" and act.label:
                self.memory.forget(act.label)
                done.append("forget")
                retrain = True
            elif act.kind == "forget_all":
                self.memory.forget_all()
                done.append("forget_all")
                retrain = True
            elif act.kind == "undo":
                last = self.memory.last_example()
                if last is not None:
                    self.memory.remove(last.id)
                    done.append("undo")
                    retrain = True
            elif act.kind == "exit":
                done.append("exit")
        if retrain:
            self.retrain()
            done.append("retrain")
        return done, stored

    # ------------------------------------------------------------ direct API
    def learn(self, label: str, frame: np.ndarray, source: str = "api") -> Reply:
        """Store a frame under a label, as "This is a/an X." would, without touching the conversation's state."""
        return self._respond(Intent("teach", label=normalise_label(label)), frame, source, keep_state=True)

    def forget(self, label: str) -> int:
        """Forget every example of a label; returns how many were removed."""
        with self._mutex:
            n = self.memory.forget(label)
            self.retrain()
            return n
