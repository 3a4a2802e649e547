"""The Agent: one encoder, one memory, one classifier head and the dialogue policy, tied together.

It carries out what the policy decides (store the frame under a label, retrain,
forget, undo). It never prints and never reads stdin: interfaces do that.

    from fastvg import Agent, Settings
    with Agent.open("/tmp/m", Settings(encoder="efficientnet-lite0", head="prototype")) as agent:
        agent.respond("This is an apple.", frame)
        agent.recognise(frame)          # [Prediction("apple", 0.93, "sure"), ...]
        agent.model.labels              # ("apple", ...): a read-only view for measurements
"""

from __future__ import annotations

import dataclasses
import json
import logging
import threading
import time
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fastvg.config import Settings, capped_tier, default_memory_dir, tier_of
from fastvg.dialogue.intents import Intent, IntentKind, parse
from fastvg.dialogue.policy import (
    SCENE_KINDS,
    Action,
    DialogueState,
    DoneKind,
    Knowledge,
    Prediction,
    decide,
    decide_scene,
)
from fastvg.errors import FastvgError
from fastvg.fewshot.base import Head, create_head, supports_partial_fit
from fastvg.fewshot.calibration import (
    PRIOR,
    ConfidenceModel,
    calibration_key,
    fit_confidence,
    recalibrate_after,
    saved_model,
    saved_text,
)
from fastvg.fewshot.regions import (
    REGION_SIDE,
    LabelOrder,
    RegionCalibration,
    ViewTally,
    region_view,
    views_next_example,
)
from fastvg.fewshot.views import (
    FRAME,
    VIEW_SUFFIX,
    ViewChoice,
    choose_view,
    object_view,
    per_label_sampled,
    represent,
    represent_region,
    sample_rows,
    view_key,
)
from fastvg.grounding import Detection, clip_box
from fastvg.grounding import detector as grounding
from fastvg.memory.labels import normalise_label
from fastvg.memory.store import Example, ImportReport, Memory
from fastvg.vision.encoders import ENCODERS, Encoder, feature_key, load_encoder
from fastvg.vision.preprocess import image_hash, validate_frame
from fastvg.vision.stream import FrameTrack, SameObjectGate

log = logging.getLogger(__name__)
#: The memory's meta key of the saved confidence model (fastvg.fewshot.calibration.saved_text).
CONFIDENCE_META = "confidence_model"
#: The memory's meta key of its saved view choice (fastvg.fewshot.views), under the confidence model's key.
VIEW_META = "view_choice"
#: Most camera streams whose last frames are kept (fastvg.vision.stream): one per browser tab, camera or topic;
#: the one unused longest is dropped first.
MAX_STREAMS = 64


@dataclass(frozen=True)
class Reply:
    """What the agent said and did.

    text: the reply; intent: the utterance's intent kind; label / confidence:
    what the reply is about; actions: what was done ("store", "retrain",
    "forget", "forget_all", "undo", "exit"); predictions: scores of the frame
    when it was recognised; example: the stored example, if one was stored;
    box: the region of the frame the reply is about (x0, y0, x1, y1), when a
    point or box was given or an object was picked out of a scene;
    detections: the objects found, for the scene questions ("Where is ...").
    """

    text: str
    intent: IntentKind
    label: str | None = None
    confidence: float | None = None
    actions: tuple[DoneKind, ...] = ()
    predictions: tuple[Prediction, ...] = ()
    example: Example | None = None
    done: bool = False
    box: tuple[int, int, int, int] | None = None
    detections: tuple[Detection, ...] = ()

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form, as the HTTP API returns it."""
        return {
            "text": self.text,
            "intent": self.intent,
            "label": self.label,
            "confidence": self.confidence,
            "actions": list(self.actions),
            "predictions": [{"label": p.label, "score": p.score, "tier": p.tier} for p in self.predictions],
            "example": self.example.as_dict() if self.example else None,
            "done": self.done,
            "box": list(self.box) if self.box else None,
            "detections": [d.as_dict() for d in self.detections],
        }


@dataclass
class _Frame:
    pixels: np.ndarray
    sha256: str
    features: np.ndarray
    source: str = "camera"
    box: tuple[int, int, int, int] | None = None  # the region of the frame given, when pixels are a crop of it
    #: features of the frame's object view (fewshot.views), when computed; a region is its own object view
    objects: np.ndarray | None = None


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
    #: what the head's scores mean in this memory (fitted with the head), and examples per label (tier cap)
    confidence: ConfidenceModel = PRIOR
    counts: dict[str, int] = field(default_factory=dict)
    #: the first labels of counts in the region model's order (fewshot.regions.LabelOrder), kept with them
    order: LabelOrder = field(default_factory=LabelOrder)
    calibrated_rows: int = 0  # support rows when the confidence model was fitted
    #: the view the head is fitted on and frames are recognised in (fewshot.views), chosen with the confidence model
    view: ViewChoice = FRAME


@dataclass(frozen=True)
class ModelView:
    """A read-only snapshot of what the agent recognises with, for measurements and inspection.

    head: the fitted head (None when nothing is taught); treat it as
    read-only and predict through :meth:`predict_proba`, which takes the
    agent's head lock. labels: the labels the head knows (every taught label:
    those still learning are recognised too, at most "not sure").
    support: every stored example's rows as the head sees them (n, dim), in
    store order, a read-only array: the encoder's features of the frame, or of
    the memory's chosen view (``view``, fewshot.views); support_labels / ids:
    each row's label and example id.
    trained_at: when the head was last fitted or updated (time.time()).
    confidence: the memory's confidence model (fastvg.fewshot.calibration).
    """

    head: Head | None
    labels: tuple[str, ...]
    support: np.ndarray
    support_labels: tuple[str, ...]
    ids: tuple[int, ...]
    trained_at: float
    _lock: threading.Lock = field(repr=False, compare=False)
    confidence: ConfidenceModel = PRIOR
    view: ViewChoice = FRAME

    @property
    def classes(self) -> tuple[str, ...]:
        """The head's columns, in the order of predict_proba (empty when nothing is learned)."""
        return () if self.head is None else tuple(str(c) for c in self.head.classes_)

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """The head's (n, n_classes) confidences for rows as the head sees them (support's kind; 0 columns when
        nothing is learned)."""
        x = np.asarray(features, dtype=np.float32).reshape(-1, self.support.shape[1])
        if self.head is None:
            return np.zeros((x.shape[0], 0), dtype=np.float32)
        with self._lock:
            return self.head.predict_proba(x)


class _Support:
    """The agent's in-memory copy of every stored example's features, rows in store order.

    Loaded from the memory in bulk once, then kept in step with what the agent
    stores and deletes, so learning never reads SQLite. ``pending`` lists the
    rows the head has not seen yet (stored since the last update of the head).
    ``objects``: the object-view features (fewshot.views) of the examples that
    have them at hand, by example id; ``view``: the view the head is fitted in.
    """

    def __init__(self, dim: int) -> None:
        self._x = np.empty((64, dim), dtype=np.float32)
        self.n = 0
        self.labels: list[str] = []
        self.ids: list[int] = []
        self.pending: list[int] = []
        self.objects: dict[int, np.ndarray] = {}
        self.looked_up: set[int] = set()  # ids whose object view was looked for in the memory's feature table
        self.view = "frame"

    @classmethod
    def load(cls, memory: Memory, encoder: Encoder) -> _Support:
        """Every example's features for this encoder, in one bulk read (computed only where missing)."""
        x, labels, ids = memory.feature_matrix(encoder)
        sup = cls(encoder.dim)
        sup.n, sup.labels, sup.ids = len(labels), list(labels), list(ids)
        sup._x = np.empty((sup.n + max(64, sup.n // 4), encoder.dim), dtype=np.float32)
        sup._x[: sup.n] = x
        sup.pending = list(range(sup.n))
        return sup

    @property
    def x(self) -> np.ndarray:
        """Features (n, dim) of the rows, a view."""
        return self._x[: self.n]

    def append(self, example_id: int, label: str, vector: np.ndarray, objects: np.ndarray | None = None) -> None:
        """Add one stored example (amortised O(dim): the buffer grows by half when full), with its object view's
        features when known."""
        if self.n == self._x.shape[0]:
            grown = np.empty((self._x.shape[0] * 3 // 2 + 64, self._x.shape[1]), dtype=np.float32)
            grown[: self.n] = self._x[: self.n]
            self._x = grown
        self._x[self.n] = vector
        if objects is not None:
            self.objects[example_id] = np.asarray(objects, dtype=np.float32)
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
        live = set(self.ids)
        self.objects = {i: v for i, v in self.objects.items() if i in live}

    def head_rows(self, rows: Sequence[int] | None = None) -> np.ndarray:
        """The rows (default all) as the head sees them in this view (the frame's: a view, no copy); the object
        view's features must be at hand for them (Agent._object_rows)."""
        if self.view == "frame":
            return self.x if rows is None else self.x[np.asarray(rows, dtype=np.int64)]
        picked = range(self.n) if rows is None else rows
        x = self.x if rows is None else self.x[np.asarray(rows, dtype=np.int64)]
        objects = np.stack([self.objects[self.ids[r]] for r in picked]) if len(x) else x
        return represent(self.view, x, objects)

    def rows_of(self, labels: set[str]) -> np.ndarray:
        """Boolean mask of the rows whose label is in labels."""
        return np.fromiter((lbl in labels for lbl in self.labels), dtype=bool, count=self.n)


class Agent:
    """A tutor-taught visual agent over one memory directory."""

    def __init__(self, memory: Memory, encoder: Encoder | None, settings: Settings, lazy: bool = False) -> None:
        self.memory = memory
        self.settings = settings
        self._encoder = encoder  # None: loaded from settings.encoder on first use
        self.conversation = Conversation()
        self._mutex = threading.RLock()  # mutations are serialised; recognition reads self._model
        self._recent: OrderedDict[str, np.ndarray] = OrderedDict()  # features of the last frames seen
        self._recent_lock = threading.Lock()
        self._tracks: OrderedDict[str, FrameTrack] = OrderedDict()  # each camera stream's last frames
        self._tracks_lock = threading.Lock()
        #: the same-object gate and the (example id, label) rows it was read from
        self._gate: tuple[tuple[tuple[int, str], ...], SameObjectGate | None] | None = None
        self._head_lock = threading.Lock()  # held while a head is updated in place or used to predict
        self._model = _Model(None)
        self._support = _Support(1)
        self._loaded = False  # support set and head built (retrain); lazy agents build them on first use
        self._regions = RegionCalibration()  # the confidence model of crops (grounding), fitted when first needed
        self._last_scan: tuple[str, object, grounding.Scan] | None = None  # (frame hash, model, scan) of the last frame
        if not lazy:
            self.retrain()

    @classmethod
    def open(
        cls,
        memory_dir: str | Path | None = None,
        settings: Settings | None = None,
        *,
        encoder: Encoder | None = None,
        lazy: bool = False,
    ) -> Agent:
        """Open the agent of a memory directory (default: $FASTVG_MEMORY or the per-user data dir).

        settings names the encoder and the head (and the head's parameters): the
        agent runs ``settings.encoder``. encoder: an already loaded encoder to use
        instead (tests, benchmarks, a process that runs several agents); then
        ``settings.encoder`` is set to its name. lazy: load the encoder and fit
        the head only when first needed (editing the memory, as `fastvg memory
        forget` does, then never loads them); by default both are ready on return.
        """
        settings = settings or Settings()
        if encoder is None:
            ENCODERS.get(settings.encoder)  # fail on a bad encoder name before the memory is locked
            if not lazy:
                encoder = load_encoder(settings.encoder)
        elif encoder.name != settings.encoder:
            settings = dataclasses.replace(settings, encoder=encoder.name)
        cls._new_head(settings)  # fail on a bad head name or parameter before the memory is locked
        memory = Memory.open(memory_dir if memory_dir is not None else default_memory_dir())
        try:
            return cls(memory, encoder, settings, lazy=lazy)
        except BaseException:
            memory.close()
            raise

    def close(self) -> None:
        """Release the memory, first keeping the models fitted while learning (_keep_fitted)."""
        try:
            self._keep_fitted()
        except Exception:  # keeping them saves the next open some time; failing to must not lose the close
            log.exception("could not keep the confidence model with the memory")
        finally:
            self.memory.close()

    def _keep_fitted(self) -> None:
        """Write the confidence model and view choice with the memory when they were (re)fitted on exactly the
        examples it holds while the agent learned: incremental recalibrations are not written as they happen
        (a learn stays one commit), so without this a chat that learned leaves a memory the next open fits again
        (0.6 s at 10,000 labels x 5). The keys are the ones a full refit would read (calibration_key), and the
        fits are the ones it would make: the same rows, settings and seed."""
        model, sup = self._model, self._support
        if not self._loaded or self.memory.readonly or model.head is None or sup.pending:
            return
        if model.calibrated_rows != sup.n or not self.settings.dialogue.calibrated or not model.confidence.calibrated:
            return
        key = self._confidence_key()
        if saved_model(self.memory.get_meta(CONFIDENCE_META), key) is None:
            self.memory.set_meta(CONFIDENCE_META, saved_text(model.confidence, key))
        choice_key = self._view_choice_key()
        if self._saved_view_choice(choice_key) is None:
            self._keep_view_choice(choice_key, model.view)

    def __enter__(self) -> Agent:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @staticmethod
    def _new_head(settings: Settings) -> Head:
        """An unfitted head of the settings' name, seed and parameters."""
        return create_head(settings.head, seed=settings.seed, **settings.head_params)

    @property
    def encoder(self) -> Encoder:
        """The image encoder (loaded on first use by a lazy agent)."""
        if self._encoder is None:
            with self._mutex:
                if self._encoder is None:
                    self._encoder = load_encoder(self.settings.encoder)
        return self._encoder

    def _ensure_model(self) -> None:
        """Build the support set and the head if this (lazy) agent has not yet."""
        if not self._loaded:
            with self._mutex:
                if not self._loaded:
                    self.retrain()

    # ------------------------------------------------------------ knowledge
    @property
    def model(self) -> ModelView:
        """A read-only snapshot of the head and the support set (see ModelView); costs no copy of the features."""
        self._ensure_model()
        with self._mutex:
            model, sup = self._model, self._support
            support = sup.head_rows().view()
            support.flags.writeable = False
            return ModelView(
                model.head,
                model.labels,
                support,
                tuple(sup.labels),
                tuple(sup.ids),
                model.trained_at,
                self._head_lock,
                model.confidence,
                model.view,
            )

    @property
    def view(self) -> str:
        """The view the memory recognises frames in: "frame", "object" or "both" (fastvg.fewshot.views)."""
        self._ensure_model()
        return self._model.view.view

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
            self._loaded = True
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
            sup.pending, sup.view = [], "frame"
            return
        view = self._choose_view(saved=True)
        self._set_view(view.view)
        head = self._new_head(self.settings)
        head.fit(sup.head_rows(), list(sup.labels))
        sup.pending = []
        counts = dict(Counter(sup.labels))
        self._model = _Model(
            head,
            tuple(sorted(counts)),
            confidence=self._calibrate(saved=True),
            counts=counts,
            order=LabelOrder.of(counts),
            calibrated_rows=sup.n,
            view=view,
        )

    def _confidence_key(self) -> str:
        """The key a confidence model is kept under: these examples, these settings, and the view the head sees
        the rows in (part of what the model was fitted on; calibration_key)."""
        sup = self._support
        return calibration_key(sup.ids, sup.labels, {**self._context(), "view": sup.view})

    def _context(self) -> dict[str, object]:
        """What a saved confidence model or view choice depends on besides the examples (calibration_key)."""
        return {
            "encoder": feature_key(self.encoder),  # the name, or name and recipe where features depend on it
            "head": self.settings.head,
            "head_params": dict(self.settings.head_params),
            "seed": self.settings.seed,
            "dialogue": dataclasses.asdict(self.settings.dialogue),
        }

    def _choose_view(self, saved: bool = False) -> ViewChoice:
        """The view this memory recognises in (fewshot.views.choose_view), decided on its own examples.

        Reads the object views of a bounded, stable sample of the examples (sample_rows) that are in the memory's
        feature table (stored with the examples; nothing is encoded here: examples without one, e.g. imported,
        are left out). saved: as for _calibrate, the choice kept with the memory under the calibration key is
        reused, and a new one kept.
        """
        sup = self._support
        key = ""
        if saved:
            key = self._view_choice_key()
            kept = self._saved_view_choice(key)
            if kept is not None:
                return kept
        rows = [int(r) for r in sample_rows(sup.labels, sup.ids)]
        self._object_rows(rows, encode=False)
        rows = [r for r in rows if sup.ids[r] in sup.objects]
        choice = FRAME
        if rows:
            objects = np.stack([sup.objects[sup.ids[r]] for r in rows])
            choice = choose_view(sup.x[np.asarray(rows)], objects, [sup.labels[r] for r in rows])
        if saved:
            self._keep_view_choice(key, choice)
        return choice

    def _view_choice_key(self) -> str:
        """The key a view choice is kept under: these examples, these settings (calibration_key)."""
        return calibration_key(self._support.ids, self._support.labels, {**self._context(), "what": VIEW_META})

    def _saved_view_choice(self, key: str) -> ViewChoice | None:
        """The view choice kept with the memory under key, or None (none kept, another key, unreadable)."""
        text = self.memory.get_meta(VIEW_META)
        if text:
            try:
                kept = json.loads(text)
                if isinstance(kept, dict) and kept.get("key") == key:
                    return ViewChoice.from_dict(kept["choice"])
            except (ValueError, KeyError, TypeError, AssertionError):
                pass  # unreadable: choose again
        return None

    def _keep_view_choice(self, key: str, choice: ViewChoice) -> None:
        """Keep a view choice with the memory under key."""
        self.memory.set_meta(VIEW_META, json.dumps({"key": key, "choice": choice.as_dict()}))

    def _set_view(self, view: str) -> None:
        """Fit the head in this view from now on: every example's object view is brought to hand (from the
        feature table, else encoded from its stored image, once) when it is not the frame."""
        sup = self._support
        if view != "frame":
            self._object_rows(range(sup.n), encode=True)
        sup.view = view

    def _object_rows(self, rows: Iterable[int], encode: bool) -> None:
        """Bring the object-view features of these support rows to hand: read from the memory's feature table
        (``<encoder>@object``, written with the examples), and, with encode, the rest computed from the stored
        images and kept there."""
        sup = self._support
        want = [sup.ids[r] for r in rows if sup.ids[r] not in sup.objects]
        want = [i for i in want if encode or i not in sup.looked_up]
        if not want:
            return
        name = view_key(feature_key(self.encoder))
        examples = [e for e in (self.memory.get(i) for i in want) if e is not None]
        found = self.memory.features.get_many(name, [e.image_sha256 for e in examples])
        sup.looked_up.update(want)
        missing = [e for e in examples if e.image_sha256 not in found]
        if encode and missing:
            log.info("encoding the object view of %d stored examples", len(missing))
            for start in range(0, len(missing), 32):
                chunk = missing[start : start + 32]
                feats = self.encoder.encode([object_view(self.memory.load_image(e)) for e in chunk])
                new = {e.image_sha256: feats[k] for k, e in enumerate(chunk)}
                if not self.memory.readonly:
                    self.memory.features.put_many(name, new)
                found.update(new)
        for e in examples:
            if e.image_sha256 in found:
                sup.objects[e.id] = np.asarray(found[e.image_sha256], dtype=np.float32)

    def _calibrate(self, saved: bool = False) -> ConfidenceModel:
        """The memory's confidence model, fitted on its own examples (bounded cost, see fewshot.calibration).

        saved (a full refit: opening, retrain): the model kept with the memory when it was fitted on exactly
        these examples with these settings, else a fit, then kept (so reopening an unchanged memory fits
        nothing); incremental recalibrations are written only when the agent closes (_keep_fitted).
        """
        if not self.settings.dialogue.calibrated:
            return PRIOR
        sup = self._support
        key = ""
        if saved:
            key = self._confidence_key()
            kept = saved_model(self.memory.get_meta(CONFIDENCE_META), key)
            if kept is not None:
                return kept
        model = fit_confidence(
            lambda: self._new_head(self.settings),
            sup.head_rows(),
            sup.labels,
            self.settings.dialogue,
            seed=self.settings.seed,
        )
        if saved:
            self.memory.set_meta(CONFIDENCE_META, saved_text(model, key))
        return model

    def _update_model(self) -> None:
        """Bring the head up to date with the rows it has not seen: partial_fit when the head has it, else refit.

        partial_fit changes the head in place under the head lock, so a
        recognition in another thread waits for it (milliseconds) and never sees
        a half-updated head; a refit builds a new head and swaps it in whole.
        """
        model, sup = self._model, self._support
        if model.head is None or not supports_partial_fit(model.head):
            self._refit()
            return
        ready = list(sup.pending)
        if ready:
            recalibrate = recalibrate_after(model.calibrated_rows, sup.n)
            view = self._choose_view() if recalibrate else model.view
            if view.view != sup.view:  # the memory now recognises in another view: the head is fitted anew in it
                self._refit()
                return
            if sup.view != "frame":
                self._object_rows(ready, encode=True)  # imported or restored rows
            rows = sup.head_rows(ready)
            with self._head_lock:
                model.head.partial_fit(rows, [sup.labels[i] for i in ready])  # type: ignore[attr-defined]
            counts, order = dict(model.counts), model.order
            for i in ready:
                if sup.labels[i] not in counts:
                    order = order.plus(sup.labels[i])
                counts[sup.labels[i]] = counts.get(sup.labels[i], 0) + 1
            confidence, rows_at = model.confidence, model.calibrated_rows
            if recalibrate:
                confidence, rows_at = self._calibrate(), sup.n
            model = _Model(
                model.head,
                tuple(sorted(counts)),
                confidence=confidence,
                counts=counts,
                order=order,
                calibrated_rows=rows_at,
                view=view,
            )
            sup.pending = []
        self._model = model

    # ------------------------------------------------------------ seeing
    def _see(self, frame: np.ndarray, source: str = "camera") -> _Frame:
        """The frame encoded whole, and in its object view too when the memory recognises in that view."""
        pixels = validate_frame(frame)
        digest = image_hash(pixels)
        seen = _Frame(pixels, digest, self._encoded(digest, lambda: pixels), source)
        if self._model.view.view != "frame":
            self._objects_of(seen)
        return seen

    def _encoded(self, key: str, pixels: Callable[[], np.ndarray]) -> np.ndarray:
        """Features of the pixels (computed on demand), kept for the last 64 keys seen."""
        with self._recent_lock:
            feats = self._recent.get(key)
        if feats is None:
            feats = self.encoder.encode([pixels()])[0]
            with self._recent_lock:
                self._recent[key] = feats
                while len(self._recent) > 64:
                    self._recent.popitem(last=False)
        return feats

    def _objects_of(self, seen: _Frame) -> np.ndarray:
        """The features of a seen frame's object view (fewshot.views.object_view: one more encode, kept with the
        frame); a region of a frame (a point or a box) is its own object view."""
        if seen.objects is None:
            if seen.box is not None:
                seen.objects = seen.features
            else:
                seen.objects = self._encoded(seen.sha256 + VIEW_SUFFIX, lambda: object_view(seen.pixels))
        return seen.objects

    def _query_rows(self, seen: _Frame, model: _Model) -> np.ndarray:
        """A seen frame's row as the head of model sees it (its view; a region: as regions are, represent_region)."""
        view = model.view.view
        if view == "frame":
            return seen.features[None, :]
        if seen.box is not None:
            return represent_region(view, seen.features[None, :])
        return represent(view, seen.features[None, :], self._objects_of(seen)[None, :])

    def _scores(self, seen: _Frame, top: int | None = None) -> list[Prediction]:
        self._ensure_model()
        model = self._model
        if model.head is None:
            return []
        rows = self._query_rows(seen, model)
        with self._head_lock:
            proba = model.head.predict_proba(rows)
            classes = model.head.classes_
        calibrated = self.settings.dialogue.calibrated
        # a region of a frame (a point or a box) is judged as grounding judges regions, a frame as the memory's frames
        confidence = model.confidence if seen.box is None or not calibrated else self._region_confidence()
        conf = confidence.confidence(proba)[0] if calibrated else proba[0]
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
            tier = confidence.tier(c) if calibrated else tier_of(c, self.settings.dialogue)
            out.append(Prediction(label, c, capped_tier(tier, model.counts.get(label, 0), self.settings.dialogue)))
        return out

    def recognise(self, frame: np.ndarray, top: int | None = None, stream: str | None = None) -> list[Prediction]:
        """Every label with its confidence and tier for this frame, best first (empty when nothing is taught).

        score: the memory's estimate that the label is right; tier: the wording
        the dialogue would use ("sure", "likely", "unsure", "unknown"; labels
        still learning are at most "unsure"): what an overlay or a robot topic
        should show. top: only the best that many (the same first entries,
        cheaper with many labels). stream: the live camera the frame comes
        from (any key naming it: "server", a browser tab, a ROS camera): with
        Settings.stream_fusion the frame is recognised together with that
        camera's last frames of the same object (_evidence); None: the frame alone.
        """
        return self._scores(self._evidence(self._see(frame), stream), top)

    # ------------------------------------------------------------ evidence from the stream
    def _same_object_gate(self) -> SameObjectGate | None:
        """The gate that tells whether two frames show the same object, from the memory's examples as they are
        now (fastvg.vision.stream.SameObjectGate, on the frame features of the bounded sample the view choice
        reads: each label's earliest examples, at most 600 rows); None when the memory is too small to say.

        Computed again only when that sample changes (a new label, a label's first examples, a forget or a
        rename; 10 to 20 ms, the gate's quantile read from at most GATE_ROWS of those rows), not for every
        example stored beyond it."""
        if self._model.head is None:
            return None
        sup = self._support
        x = sup.x  # the rows there now: learning in another thread may append (or forget) meanwhile
        n = min(x.shape[0], len(sup.labels), len(sup.ids))
        labels, ids = list(sup.labels[:n]), list(sup.ids[:n])
        rows = sample_rows(labels, ids)
        key = tuple((ids[r], labels[r]) for r in rows)
        cached = self._gate
        if cached is not None and cached[0] == key:
            return cached[1]
        gate = SameObjectGate.from_examples(x[rows], [labels[r] for r in rows]) if len(rows) else None
        self._gate = (key, gate)
        return gate

    def _evidence(self, seen: _Frame, stream: str | None) -> _Frame:
        """What a seen frame is recognised by: with a stream (Settings.stream_fusion), its features fused with the
        stream's earlier frames of the same object (FrameTrack, gated by _same_object_gate); else the frame.

        Only for recognition: what is stored (teaching, a correction) is always the frame's own features, and a
        region of a frame (a point, a box, grounding) is one frame. The tracks are not reset when the memory
        changes: they hold what the camera saw, which learning or forgetting does not make untrue, and the gate is
        read from the memory as it is at each frame (an emptied memory has none: the frame alone).
        """
        if stream is None or not self.settings.stream_fusion or seen.box is not None:
            return seen
        self._ensure_model()  # a lazy agent's first frame is judged by the memory's gate too
        gate = self._same_object_gate()
        with self._tracks_lock:
            track = self._tracks.pop(stream, None) or FrameTrack()
            self._tracks[stream] = track  # the most recently used last
            while len(self._tracks) > MAX_STREAMS:
                self._tracks.popitem(last=False)
            fused = track.add(seen.features, gate, time.monotonic(), key=seen.sha256, objects=seen.objects)
        if fused.frames == 1:
            return seen
        return _Frame(seen.pixels, seen.sha256, fused.features, seen.source, None, fused.objects)

    # ------------------------------------------------------------ talking
    @property
    def state(self) -> DialogueState:
        """Where the agent's own conversation stands."""
        return self.conversation.state

    @state.setter
    def state(self, value: DialogueState) -> None:
        self.conversation.state = value

    def respond(
        self,
        text: str,
        frame: np.ndarray | None = None,
        source: str = "camera",
        point: tuple[float, float] | None = None,
        box: Sequence[float] | None = None,
        conversation: Conversation | None = None,
        stream: str | None = None,
    ) -> Reply:
        """Answer one utterance about the frame in front of the camera (None when there is none).

        point (x, y) or box (x0, y0, x1, y1), in pixels of frame: what "this"
        is in "What is this?" / "This is a/an X." (teaching stores the
        object's crop). Without either, "What is this?" is about the object
        nearest the frame's centre when several are recognised, else the whole frame.
        conversation: whose dialogue this is (default: the agent's own); the memory is shared by all.
        stream: the live camera the frame comes from (as for recognise): "What is this?" about the whole frame is
        answered from the camera's last frames of the same object; what is stored is always this frame.
        A frame that cannot be used (empty, wrong type, too small) raises InvalidImageError;
        interfaces show its message.
        """
        intent = parse(text)
        if intent.kind in SCENE_KINDS:
            return self._respond_scene(intent, frame, conversation)
        return self._respond(
            intent, frame, source, keep_state=False, point=point, box=box, conversation=conversation, stream=stream
        )

    def _respond(
        self,
        intent: Intent,
        frame: np.ndarray | None,
        source: str,
        keep_state: bool,
        point: tuple[float, float] | None = None,
        box: Sequence[float] | None = None,
        conversation: Conversation | None = None,
        stream: str | None = None,
    ) -> Reply:
        self._ensure_model()
        conv = conversation if conversation is not None else self.conversation
        with self._mutex:
            state = DialogueState() if keep_state else conv.state
            # a frame is looked at to teach or to ask; a correction or a name ("No, this is a cup.", "cup") only
            # when it comes with a point or a box: then it is about that region, not the question's
            pointing = point is not None or box is not None
            seen = (
                self._see_pointed(frame, source, intent.kind, point, box)
                if frame is not None
                and (intent.kind in ("teach", "ask") or (pointing and intent.kind in ("no", "name") and intent.label))
                else None
            )
            # the answer may read the stream's last frames; the frame kept for "no, it is ..." is this one alone
            scores = self._scores(self._evidence(seen, stream)) if (seen is not None and intent.kind == "ask") else None
            last = self.memory.last_example()
            knowledge = Knowledge(
                counts=self.memory.labels(), last_label=last.label if last else None, has_frame=seen is not None
            )
            decision = decide(state, intent, knowledge, scores, self.settings.dialogue)
            # "No, this is a cup." names the region the question was about, unless the user points at another
            # one with it: then the pointed region is what "this" is (a box dragged round the cup)
            pointed = seen is not None and pointing
            done, stored = self._carry_out(decision.actions, seen, seen if pointed else conv.pending)
            if not keep_state:
                if intent.kind == "ask" and seen is not None:
                    conv.pending = seen
                elif decision.state.awaiting not in ("confirm", "label"):
                    conv.pending = None
                conv.state = decision.state
            return Reply(
                decision.text,
                decision.intent,
                decision.label,
                decision.confidence,
                tuple(done),
                tuple(scores or ()),
                stored,
                done=any(a.kind == "exit" for a in decision.actions),
                box=seen.box if seen is not None else None,
            )

    def _carry_out(
        self, actions: tuple[Action, ...], seen: _Frame | None, pending: _Frame | None = None
    ) -> tuple[list[DoneKind], Example | None]:
        done: list[DoneKind] = []
        stored: Example | None = None
        retrain = refit = False
        for act in actions:
            if act.kind == "store":
                frame = pending if act.frame == "pending" else seen
                if frame is None:
                    raise FastvgError("There is no frame to store; show the object and say it again.")
                features = {feature_key(self.encoder): frame.features}
                objects = frame.objects
                if objects is None and self._wants_objects(act.label):
                    objects = self._objects_of(frame)
                if objects is not None:  # the one write path of object views: with the example's own features
                    features[view_key(feature_key(self.encoder))] = objects
                if views_next_example(act.label or "", self._model.counts, order=self._model.order):
                    # the region model's view of it, now (one encode) rather than at the first look at a scene
                    features[self._region_key()] = self._region_views([frame.pixels])[0]
                stored = self.memory.add(frame.pixels, act.label or "", source=frame.source, features=features)
                self._support.append(stored.id, stored.label, frame.features, objects)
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

    def _wants_objects(self, label: str | None) -> bool:
        """Whether an example stored under label needs its object view now: the memory recognises in a view
        that uses it, or the example is among those its view choice reads (each label's earliest, sample_rows)."""
        if self._model.view.view != "frame":
            return True
        counts = self._model.counts
        n_labels = len(counts) + (label not in counts)
        return counts.get(label or "", 0) < per_label_sampled(n_labels)

    def _drop_label(self, label: str) -> None:
        """Remove a forgotten label's rows from the in-memory features."""
        gone = normalise_label(label)
        self._support.keep(np.array([lbl != gone for lbl in self._support.labels], dtype=bool))

    # ------------------------------------------------------------ the one write path
    # Every change to the memory goes through these methods (interfaces never call the memory's
    # writing methods): each keeps the in-memory support set and the head in step, so no change
    # needs a full reload of the stored features. A lazy agent that has not built them yet only
    # changes the memory: they are built from it on first use.
    def learn(
        self,
        label: str,
        frame: np.ndarray,
        source: str = "api",
        point: tuple[float, float] | None = None,
        box: Sequence[float] | None = None,
    ) -> Reply:
        """Store a frame under a label, as "This is a/an X." would, without touching the conversation's state.

        point / box: store only the object there (its crop), as with respond().
        """
        return self._respond(
            Intent("teach", label=normalise_label(label)), frame, source, keep_state=True, point=point, box=box
        )

    def forget(self, label: str) -> int:
        """Forget every example of a label; returns how many were removed."""
        with self._mutex:
            n = self.memory.forget(label)
            if self._loaded:
                self._drop_label(label)
                self._refit()
            return n

    def forget_all(self) -> int:
        """Forget every example of every label; returns how many were removed."""
        with self._mutex:
            n = self.memory.forget_all()
            if self._loaded:
                self._support.keep(np.zeros(self._support.n, dtype=bool))
                self._refit()
            return n

    def remove_example(self, example_id: int) -> Example:
        """Remove one stored example (FastvgError when there is none with that id); returns it."""
        with self._mutex:
            ex = self.memory.remove(example_id)
            if self._loaded:
                self._support.keep(np.array([i != ex.id for i in self._support.ids], dtype=bool))
                self._refit()
            return ex

    def undo(self) -> Example | None:
        """Remove the example stored last; returns it (None when the memory is empty)."""
        with self._mutex:
            last = self.memory.last_example()
            return None if last is None else self.remove_example(last.id)

    def rename(self, old: str, new: str) -> int:
        """Give a label's examples a new label (merging into it if it exists); returns how many moved."""
        with self._mutex:
            old_n, new_n = normalise_label(old), normalise_label(new)
            moved = self.memory.rename(old_n, new_n)
            if self._loaded:
                self._support.labels = [new_n if lbl == old_n else lbl for lbl in self._support.labels]
                self._refit()
            return moved

    def import_frames(
        self, items: Iterable[tuple[str, np.ndarray, str]], total: int | None = None, desc: str = "importing"
    ) -> tuple[int, int]:
        """Add (label, frame, source) items in batches, skipping duplicates; returns (added, skipped).

        Features are computed once per batch and stored with the rows, with the region views the region model
        will read (stored_views); the head learns the new rows incrementally (a lazy agent fits it now, see
        _take_new_examples).
        """
        with self._mutex:
            after = self._last_id()
            added, skipped = self.memory.import_frames(
                items, encoder=self.encoder, total=total, desc=desc, more=self.stored_views()
            )
            self._take_new_examples(after)
            return added, skipped

    def import_folder(
        self, root: str | Path, per_label: int | None = None, source_prefix: str = "import"
    ) -> ImportReport:
        """Add the images of an ImageFolder tree (``<label>/<image>``); see Memory.import_folder."""
        with self._mutex:
            after = self._last_id()
            report = self.memory.import_folder(
                root, per_label=per_label, encoder=self.encoder, source_prefix=source_prefix, more=self.stored_views
            )
            self._take_new_examples(after)
            return report

    def _last_id(self) -> int:
        last = self.memory.last_example()
        return last.id if last is not None else 0

    def _take_new_examples(self, after: int) -> None:
        """Append the examples stored after id ``after`` (with their stored features) and update the head.

        A lazy agent (`fastvg memory import`) builds its model now instead, as an open would: the memory then
        keeps the confidence model and view choice fitted on what it holds (and its feature snapshot), so the
        next open reads them instead of fitting (0.6 s at 10,000 labels x 5), while the import's encoder is
        loaded anyway.
        """
        if not self._loaded:
            if self._last_id() > after:
                self.retrain()
            return
        new = [e for e in self.memory.examples() if e.id > after]
        if not new:
            return
        found = self.memory.features.get_many(feature_key(self.encoder), [e.image_sha256 for e in new])
        missing = [e for e in new if e.image_sha256 not in found]
        if missing:
            feats = self.encoder.encode([self.memory.load_image(e) for e in missing])
            found.update({e.image_sha256: feats[i] for i, e in enumerate(missing)})
        for e in sorted(new, key=lambda e: e.id):
            self._support.append(e.id, e.label, found[e.image_sha256])
        self._update_model()

    # ------------------------------------------------------------ grounding (regions of a frame)
    @property
    def region_model(self) -> ConfidenceModel:
        """The confidence model grounding scores regions with (with its presence offsets), fitted if it is not yet."""
        return self._region_confidence()

    def _region_key(self) -> str:
        """The name the examples' region views are kept under in the memory's feature table."""
        return f"{feature_key(self.encoder)}@region{REGION_SIDE}"

    def _region_views(self, frames: Sequence[np.ndarray]) -> np.ndarray:
        """The region model's views of these frames (fewshot.regions.region_view), encoded in one call."""
        return self.encoder.encode([region_view(f) for f in frames])

    def stored_views(
        self, planned: Iterable[str] = ()
    ) -> Callable[[Sequence[np.ndarray], Sequence[str]], list[dict[str, np.ndarray]]]:
        """The region views to store with a run of new examples (an import, the bench's memories): call the
        function returned on each batch of frames and labels, in store order, before it is stored; it gives each
        example's features to store beside its own: its region view when the region model will read it
        (fewshot.regions.ViewTally, the rule of learn's views_next_example), encoded in one call a batch, else
        nothing. planned: the labels the run will store, when known (an ImageFolder's plan), so only the views
        the memory reads once they are stored are encoded."""
        tally = ViewTally(self.memory.labels(), [normalise_label(lbl) for lbl in planned])
        name = self._region_key()

        def views(frames: Sequence[np.ndarray], labels: Sequence[str]) -> list[dict[str, np.ndarray]]:
            out: list[dict[str, np.ndarray]] = [{} for _ in labels]
            picked = [i for i, lbl in enumerate(labels) if tally.next(normalise_label(lbl))]
            if picked:
                for i, f in zip(picked, self._region_views([frames[i] for i in picked])):
                    out[i][name] = f
            return out

        return views

    def _region_confidence(self) -> ConfidenceModel:
        """The memory's confidence model for regions (fewshot.regions): its examples seen small.

        Fitted the first time grounding needs it after the frame's model was
        (re)fitted, never while learning; the views' features are kept per example.
        """
        model, sup = self._model, self._support

        def encode_views(ids: Sequence[int]) -> np.ndarray:
            # kept in the memory's feature table beside the examples' own (deleted with them), so a reopened
            # memory encodes no view again
            cache, name = self.memory.features, self._region_key()
            examples = [self.memory.get(i) for i in ids]
            found = cache.get_many(name, [e.image_sha256 for e in examples if e is not None])
            missing = [e for e in examples if e is not None and e.image_sha256 not in found]
            if missing:
                feats = self._region_views([self.memory.load_image(e) for e in missing])
                new = {e.image_sha256: feats[k] for k, e in enumerate(missing)}
                cache.put_many(name, new)
                found.update(new)
            # an example removed meanwhile (another thread) stands for itself, seen whole
            views = np.stack(
                [found[e.image_sha256] if e is not None else sup.x[sup.ids.index(i)] for i, e in zip(ids, examples)]
            )
            return represent_region(model.view.view, views)  # crops are seen as grounding's regions are

        def support() -> tuple[np.ndarray, list[str], list[int]]:
            n = sup.n  # the rows there now: learning in another thread may append meanwhile
            # rows below n are never written again (an append writes row n, a forget makes a new buffer), so in
            # the frame view a view of them is a snapshot: no copy of every row (0.9 s at 10,000 labels x 5)
            x = sup.x[:n] if sup.view == "frame" else sup.head_rows(range(n))
            return x, list(sup.labels[:n]), list(sup.ids[:n])

        key = (model.confidence, id(model.confidence), model.calibrated_rows, model.view.view)
        return self._regions.model(
            lambda: self._new_head(self.settings),
            support,
            encode_views,
            self.settings.dialogue,
            key,
            seed=self.settings.seed,
        )

    def _score_matrix(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Confidences (n, n_labels) of regions' feature rows and the head's classes; no columns when nothing is
        learned. The memory's region model turns the head's scores into confidences (fixed bounds read the head's
        scores themselves when the dialogue is not calibrated)."""
        model = self._model
        if model.head is None:
            return np.zeros((features.shape[0], 0), dtype=np.float32), np.empty(0, dtype=object)
        rows = represent_region(model.view.view, features)  # a crop is its own object view
        with self._head_lock:
            proba, classes = model.head.predict_proba(rows), np.asarray(model.head.classes_)
        if self.settings.dialogue.calibrated:
            proba = self._region_confidence().confidence(proba)
        return proba, classes

    def _tier(self, label: str, score: float) -> str:
        """The dialogue tier of a region's confidence (_score_matrix): the region model's tiers, or the fixed
        bounds when the dialogue is not calibrated; capped for labels still learning, as for frames."""
        dialogue = self.settings.dialogue
        tier = self._region_confidence().tier(score) if dialogue.calibrated else tier_of(score, dialogue)
        return capped_tier(tier, self._model.counts.get(label, 0), dialogue)

    def _presence(self, label: str, scores: np.ndarray) -> np.ndarray:
        """A label's region confidences as locate tests them: moved by the region model's presence offset for
        the label (fewshot.regions.label_offsets); as they are when the dialogue is not calibrated."""
        if not self.settings.dialogue.calibrated:
            return scores
        self._region_confidence()  # fitted for the current head (nothing to do when it is)
        return self._regions.presence(label, scores)

    def _scan(self, pixels: np.ndarray) -> grounding.Scan:
        """The scan of a frame (its proposals encoded and scored), reused while the frame and the head are the
        same: "Where is the X?" after a detect, or the next question about the same picture, encode nothing."""
        digest, model = image_hash(pixels), self._model
        last = self._last_scan
        if last is not None and last[0] == digest and last[1] is model:
            return last[2]
        scan = grounding.Scan(pixels, self.encoder, self._score_matrix, self._tier, presence=self._presence)
        self._last_scan = (digest, model, scan)
        return scan

    def _detect(self, pixels: np.ndarray) -> list[Detection]:
        self._ensure_model()
        if self._model.head is None:
            return []
        return self._scan(pixels).detect()

    def detect(self, frame: np.ndarray) -> list[Detection]:
        """Every learned object found in the frame, best first: Detection(label, score, box) with the box in pixels.

        The regions the memory names at least "likely" (its region model
        promises 80 % there); when there is none, its one best guess at least
        "unsure" (docs/grounding.md).
        """
        return self._detect(validate_frame(frame))

    def locate(self, frame: np.ndarray, label: str) -> list[Detection]:
        """The places where a learned label is in the frame, best first (empty when it is not there)."""
        wanted = normalise_label(label)
        self._ensure_model()
        if self._model.head is None:
            return []
        return self._scan(validate_frame(frame)).locate(wanted)

    def neighbour(self, frame: np.ndarray, label: str, side: str) -> Detection | None:
        """The object nearest the label's best place on one side ("left" / "right"); None when there is none."""
        from fastvg.grounding.relations import neighbour

        wanted = normalise_label(label)
        found = self._around(validate_frame(frame), wanted)
        anchor = found[0] if found and found[0].label == wanted else None
        return neighbour(anchor, found, side) if anchor is not None else None

    def region_named(self, frame: np.ndarray, box: Sequence[float]) -> str | None:
        """The label the agent names the region in box with (its tier at least "unsure"), or None."""
        self._ensure_model()
        pixels = validate_frame(frame)
        h, w = pixels.shape[:2]
        region = grounding.region_at(pixels, self.encoder, self._score_matrix, self._tier, box=clip_box(box, w, h))
        if region.label is None or self._tier(region.label, region.score) == "unknown":
            return None
        return region.label

    def _around(self, pixels: np.ndarray, label: str | None) -> list[Detection]:
        """The detections a scene question reads: the label's best place first (Scan.around), or all of them."""
        self._ensure_model()
        if self._model.head is None:
            return []
        scan = self._scan(pixels)
        return scan.around(label) if label is not None else scan.detect()

    def _see_pointed(
        self, frame: np.ndarray, source: str, kind: str, point: tuple[float, float] | None, box: Sequence[float] | None
    ) -> _Frame:
        """What "this" is: the region at a point or a box, the object nearest the centre of a scene, or the frame."""
        if point is None and box is None and kind != "ask":
            return self._see(frame, source)
        pixels = validate_frame(frame)
        h, w = pixels.shape[:2]
        if box is not None:
            region = grounding.region_at(pixels, self.encoder, self._score_matrix, self._tier, box=clip_box(box, w, h))
        elif point is not None:
            x, y = (float(v) for v in point)
            if not (0 <= x < w and 0 <= y < h):
                raise FastvgError(f"The point ({x:g}, {y:g}) lies outside the {w} x {h} frame; point inside it.")
            region = self._scan(pixels).region_at(x, y)
        else:
            # "What is this?" about a scene: the recognised object nearest the centre, but only when the
            # memory's own confidence cannot name the whole frame at all and two different objects are
            # recognised in it at least "likely"; any frame the frame's model can say something about is
            # answered whole, exactly as without grounding (on blurred SOTA, `fastvg simulate`, scanning
            # frames the whole-frame answer hedged on cut the turns named right from 67% to 44%).
            whole = self._see(pixels, source)
            best = self._scores(whole, top=1)
            if best and best[0].tier != "unknown":
                return whole
            confident = [d for d in self._detect(pixels) if d.tier in ("likely", "sure")]
            if len({d.label for d in confident}) < 2:
                return whole
            from fastvg.grounding.relations import nearest_to

            chosen = nearest_to(confident, w / 2.0, h / 2.0)
            assert chosen is not None
            region = grounding.region_at(pixels, self.encoder, self._score_matrix, self._tier, box=chosen.box)
        pixels_of = grounding.crop(pixels, region.box)
        return _Frame(pixels_of, image_hash(pixels_of), region.features, source, region.box)

    def _respond_scene(
        self, intent: Intent, frame: np.ndarray | None, conversation: Conversation | None = None
    ) -> Reply:
        """ "Where is the X?", "What do you see?", "Is there a/an X?", "What is left/right of the X?"."""
        conv = conversation if conversation is not None else self.conversation
        with self._mutex:
            pixels = validate_frame(frame) if frame is not None else None
            asked = None
            if intent.label is not None:
                try:
                    asked = normalise_label(intent.label)
                except FastvgError:
                    asked = None  # the policy says what is wrong with the label
            found = self._around(pixels, asked) if pixels is not None else []
            knowledge = Knowledge(counts=self.memory.labels(), has_frame=pixels is not None)
            width = pixels.shape[1] if pixels is not None else 0
            decision = decide_scene(conv.state, intent, knowledge, found, width, self.settings.dialogue)
            about = next((d for d in found if d.label == decision.label), None)
            return Reply(
                decision.text,
                decision.intent,
                decision.label,
                decision.confidence,
                box=about.box if about is not None else None,
                detections=tuple(found),
            )

    # ------------------------------------------------------------ putting removed examples back
    def removed_copies(self, examples: list[Example]) -> list[RemovedExample]:
        """What restore() needs to put these stored examples back once they are removed: call it before."""
        self._ensure_model()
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
        self._ensure_model()
        with self._mutex:
            if not removed:
                return []
            missing = [item.pixels for item in removed if item.features is None]
            encoded = iter(self.encoder.encode(missing) if missing else ())
            vectors = [item.features if item.features is not None else next(encoded) for item in removed]
            # one disk sync for the batch, then the head learns the rows incrementally, as an import does
            stored = self.memory.add_many(
                [(item.pixels, item.label, item.source) for item in removed],
                [{feature_key(self.encoder): v} for v in vectors],
            )
            for ex, v in zip(stored, vectors):
                self._support.append(ex.id, ex.label, v)
            self._update_model()
            return stored
