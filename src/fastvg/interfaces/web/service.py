"""The service behind the routes: the server's one Agent, the lock that serialises its changes, API views.

Every change to the memory goes through a writing method of the Agent (learn, respond, forget,
remove_example, rename, import_frames); the service only reads ``agent.memory``. It takes image
bytes and decodes them itself, so every route (HTTP or WebSocket) decodes the same way. It raises
domain errors (fastvg.errors), each carrying the HTTP status and ``kind`` the API answers with;
it knows nothing of HTTP.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from fastvg import __version__
from fastvg.agent import Agent, Conversation, Reply
from fastvg.dialogue.intents import needs_frame, parse
from fastvg.dialogue.policy import guess_text, tier_of, with_article
from fastvg.errors import CameraError, FastvgError, NotFoundError
from fastvg.grounding import Pointing
from fastvg.interfaces.web.archive import export_zip, read_imagefolder_zip
from fastvg.interfaces.web.camera import ServerCamera
from fastvg.interfaces.web.schemas import (
    DetectionOut,
    Detections,
    ExampleOut,
    Forgotten,
    Imported,
    LabelExamples,
    LabelOut,
    LabelsOut,
    PredictionOut,
    Predictions,
    Removed,
    Renamed,
    ReplyOut,
    Restored,
    StatusOut,
    Taught,
)
from fastvg.interfaces.web.session import Sessions, Trash, at_risk
from fastvg.interfaces.web.settings import WebSettings
from fastvg.memory.labels import normalise_label, spoken_label
from fastvg.vision.preprocess import (
    decode_image,
    encode_png,
)

#: Largest example id the store can hold (SQLite's integer); larger ids name no example.
MAX_EXAMPLE_ID = 2**63 - 1
#: Longest utterance taken (characters); the rest is cut.
MAX_TEXT_CHARS = 2000
#: Removals of up to this many examples can be undone from the page (their pixels are kept until then).
MAX_UNDOABLE = 2000


# ---------------------------------------------------------------- the service's own refusals
class UnknownLabelError(NotFoundError):
    """A label the memory does not hold."""

    kind = "no_label"


class UnknownExampleError(NotFoundError):
    """An example id the memory does not hold."""

    kind = "no_example"


class NoServerCameraError(NotFoundError):
    """The server was started without --camera."""

    kind = "no_camera"


class CameraEmptyError(CameraError):
    """The server camera gave no frame."""

    http_status, kind = 503, "camera_empty"


class EmptyTextError(FastvgError):
    """An utterance with nothing in it."""

    http_status, kind = 422, "empty_text"


class UndoExpiredError(FastvgError):
    """An undo token whose removal can no longer be put back."""

    http_status, kind = 410, "undo_expired"


class NotStoredError(FastvgError):
    """A frame the agent declined to store (e.g. the same image again)."""

    kind = "not_stored"


class BusyError(FastvgError):
    """More work from one client than the server takes at once (e.g. a live frame while one is recognised)."""

    http_status, kind = 429, "busy"


class WebService:
    """The one Agent of a server with the lock that serialises its mutations, and the API's views of it."""

    def __init__(self, agent: Agent, settings: WebSettings, camera: ServerCamera | None = None) -> None:
        self.agent = agent
        self.settings = settings
        self.camera = camera
        #: Held while the memory changes; recognition does not take it.
        self.lock = threading.Lock()
        #: The dialogue of each browser session, and what the page's Undo can put back (session.py).
        self.sessions = Sessions()
        self.trash = Trash()
        #: One per frame in use (decoded and being recognised, taught or talked about), over all clients.
        self.frame_slots = threading.BoundedSemaphore(settings.max_frames_in_flight)

    @property
    def threshold(self) -> int:
        return self.agent.settings.dialogue.learn_threshold

    # -- images in
    @contextmanager
    def decoded(self, data: bytes, name: str = "the uploaded image") -> Iterator[np.ndarray]:
        """An uploaded image as a frame, for the block (InvalidImageError when it cannot be used).

        The frame holds one of the service's frame slots from before it is decoded until the block
        ends, so at most settings.max_frames_in_flight frames (each at most MAX_FRAME_SIDE a side,
        as decode_image gives them) and their recognitions take memory at once, however many
        clients send; a caller uses the frame inside the block and keeps nothing that holds it.
        """
        with self.frame_slots:
            yield decode_image(data, name=name)

    def camera_frame(self, take: bool = False) -> np.ndarray:
        """The server camera's frame (take: for an utterance, so a replayed source moves on after it)."""
        if self.camera is None:
            raise NoServerCameraError(
                "This server has no camera of its own; start it with --camera 0 (or "
                "another source), or send the image with the request."
            )
        frame = self.camera.take() if take else self.camera.frame()
        if frame is None:
            raise CameraEmptyError(
                f"The server camera {self.camera.description} gives no frame; check that "
                "it is connected, or send the image with the request."
            )
        return frame

    def camera_png(self) -> bytes:
        return encode_png(self.camera_frame())

    # -- reading
    def status(self) -> StatusOut:
        return StatusOut(
            version=__version__,
            encoder=self.agent.encoder.name,
            head=self.agent.settings.head,
            threshold=self.threshold,
            labels=len(self.agent.memory.labels()),
            max_image_bytes=self.settings.max_image_bytes,
            camera=self.camera.description if self.camera else None,
            tiers=self.tier_bounds(),
        )

    def tier_bounds(self) -> dict[str, float | None]:
        """Lowest confidence of each dialogue tier: the memory's own when it calibrates (None: a tier it never
        uses yet), else the fixed bounds. Each prediction carries its tier; these are the page's fallback."""
        d = self.agent.settings.dialogue
        if d.calibrated:
            c = self.agent.model.confidence
            return {
                t: (None if math.isinf(v) else float(v))
                for t, v in (("sure", c.sure_at), ("likely", c.likely_at), ("unsure", c.unsure_at))
            }
        return {"sure": d.sure, "likely": d.likely, "unsure": d.unsure}

    def labels(self) -> LabelsOut:
        with self.lock:
            counts = self.agent.memory.labels()
            firsts = {lbl: self.agent.memory.examples(lbl)[0] for lbl in counts}
        return LabelsOut(
            labels=[
                LabelOut(
                    label=lbl,
                    name=spoken_label(lbl),
                    count=n,
                    learned=n >= self.threshold,
                    thumbnail=f"/api/examples/{firsts[lbl].id}/image",
                )
                for lbl, n in counts.items()
            ],
            threshold=self.threshold,
        )

    def examples(self, label: str) -> LabelExamples:
        name = normalise_label(label)
        with self.lock:
            exs = self.agent.memory.examples(name)
        if not exs:
            raise self._no_label(name)
        return LabelExamples(label=name, count=len(exs), examples=[ExampleOut.of(e) for e in exs])

    def image(self, example_id: int) -> bytes:
        """The stored PNG of an example."""
        with self.lock:
            ex = self.agent.memory.get(example_id) if 0 <= example_id <= MAX_EXAMPLE_ID else None
            if ex is None:
                raise UnknownExampleError(
                    f"There is no example {example_id}; GET /api/labels/LABEL/examples lists the examples of a label."
                )
            return self.agent.memory.image_path(ex).read_bytes()

    def export(self) -> bytes:
        """The memory as zip bytes."""
        with self.lock:
            return export_zip(self.agent.memory)

    def recognise(self, frame: np.ndarray, stream: str | None = None) -> Predictions:
        """Scores best first, each with its tier, and the best guess in the chat's words.

        stream: the live camera the frame comes from (Agent.recognise), None for an uploaded image."""
        d = self.agent.settings.dialogue
        preds = [
            PredictionOut.of(p, getattr(p, "tier", None) or tier_of(p.score, d))
            for p in self.agent.recognise(frame, stream=stream)
        ]
        return Predictions(
            predictions=preds, text=guess_text(preds[0].tier or "unknown", preds[0].label) if preds else None
        )

    def recognise_image(self, data: bytes, name: str = "the uploaded image", stream: str | None = None) -> Predictions:
        with self.decoded(data, name) as frame:
            return self.recognise(frame, stream)

    def recognise_camera(self) -> Predictions:
        """The scores of the server camera's frame (a live camera's: with its last frames of the same object)."""
        frame = self.camera_frame()  # says why when there is no camera or no frame
        return self.recognise(frame, self.camera.stream if self.camera is not None else None)

    # -- changing the memory
    def learn(self, label: str, data: bytes) -> Taught:
        """Store an uploaded image under a label, as "This is a/an X." would."""
        name = normalise_label(label)
        # the lock first: a request waiting for it holds no decoded frame
        with self.lock, self.decoded(data) as frame:
            reply = self.agent.learn(name, frame, source="web")
            count = self.agent.memory.count(name)
            if reply.example is not None:
                self.trash.clear()  # teaching moves on: what was removed before stays removed
        if reply.example is None:
            raise NotStoredError(reply.text)
        return Taught(
            example=ExampleOut.of(reply.example),
            label=name,
            count=count,
            learned=count >= self.threshold,
            text=reply.text,
            actions=list(reply.actions),
        )

    def teach_utterance(self, label: str) -> str:
        """The utterance the page's "This is a ..." button stands for."""
        return f"This is {with_article(normalise_label(label))}."

    def chat(
        self,
        text: str,
        data: bytes | None = None,
        camera: bool = False,
        name: str = "the uploaded image",
        pointing: Pointing | None = None,
        session: str | None = None,
        stream: str | None = None,
    ) -> ReplyOut:
        """One utterance about the image sent with it (or the server camera's frame when camera is set).

        pointing: respond()'s point or box (grounding.pointing_fields), in pixels of that image.
        session: whose dialogue it is (a browser tab's id; None or not valid: the agent's own). The reply
        says what the dialogue waits for (awaiting) and, when it removed examples ("forget X", "undo",
        "forget everything"), the token that puts them back (undo).
        stream: the live camera the image sent comes from (a browser tab's camera; Agent.respond), None for an
        uploaded picture; the server camera's frames use its own key when it is live.
        """
        text = text[:MAX_TEXT_CHARS]
        if not text.strip():
            raise EmptyTextError("Say something: the field 'text' is empty (try \"What is this?\").")
        conv = self.sessions.get(session) if Sessions.valid(session) else self.agent.conversation
        with self.lock:
            if data:
                with self.decoded(data, name) as frame:
                    reply, undo = self._respond(text, frame, conv, pointing or {}, stream)
            else:
                seen = self.camera_frame(take=True) if camera and needs_frame(text) else None
                gesture: Pointing = pointing if seen is not None and pointing else {}
                live = self.camera.stream if seen is not None and self.camera is not None else None
                reply, undo = self._respond(text, seen, conv, gesture, live)
            awaiting = conv.state.awaiting
        out = self._reply(reply)
        out.awaiting, out.undo = awaiting, undo
        return out

    def _respond(
        self, text: str, frame: np.ndarray | None, conv: Conversation, gesture: Pointing, stream: str | None = None
    ) -> tuple[Reply, str | None]:
        """One utterance in a conversation (the lock held), and the undo token of what it removed."""
        risky = at_risk(self.agent, parse(text), conv)
        copies = self.agent.removed_copies(risky) if 0 < len(risky) <= MAX_UNDOABLE else []
        reply = self.agent.respond(text, frame, source="web", conversation=conv, stream=stream, **gesture)
        if "store" in reply.actions:
            self.trash.clear()
        undo = None
        if copies and {"forget", "forget_all", "undo"} & set(reply.actions):
            undo = self.trash.keep(reply.intent, copies)
        return reply, undo

    def restore(self, token: str) -> Restored:
        """Put back what a removal with this undo token removed."""
        with self.lock:
            entry = self.trash.take(token)
            if entry is None:
                raise UndoExpiredError(
                    "That can no longer be undone: removed examples are kept only until the next example is stored."
                )
            what, removed = entry
            stored = self.agent.restore(removed)
            counts = self.agent.memory.labels()
        return Restored(restored=len(stored), what=what, labels=sorted({e.label for e in stored}), counts=counts)

    def export_model(self) -> bytes:
        """The learned model as a zip bundle (fastvg.export): model.onnx, labels.txt, run_model.py, README.txt."""
        from fastvg.export import export_model

        with self.lock:
            return export_model(self.agent).zip_bytes()

    # -- grounding: where the learned objects are in an image
    def locate(self, data: bytes, label: str, name: str = "the uploaded image") -> Detections:
        """The places of one learned label in an uploaded image, best first; boxes in its pixels."""
        wanted = normalise_label(label)
        with self.decoded(data, name) as frame:
            return Detections(detections=[DetectionOut.of(d) for d in self.agent.locate(frame, wanted)])

    def detect(self, data: bytes, name: str = "the uploaded image") -> Detections:
        """Every learned object found in an uploaded image, best first; boxes in its pixels."""
        with self.decoded(data, name) as frame:
            return Detections(detections=[DetectionOut.of(d) for d in self.agent.detect(frame)])

    def remove_example(self, example_id: int) -> Removed:
        with self.lock:
            ex = self.agent.memory.get(example_id) if 0 <= example_id <= MAX_EXAMPLE_ID else None
            if ex is None:
                raise UnknownExampleError(f"There is no example {example_id}; it may have been removed already.")
            copies = self.agent.removed_copies([ex])
            self.agent.remove_example(example_id)
            count = self.agent.memory.count(ex.label)
            undo = self.trash.keep("remove", copies)
        return Removed(
            removed=ExampleOut.of(ex), label=ex.label, count=count, learned=count >= self.threshold, undo=undo
        )

    def forget(self, label: str) -> Forgotten:
        name = normalise_label(label)
        with self.lock:
            exs = self.agent.memory.examples(name)
            copies = self.agent.removed_copies(exs) if len(exs) <= MAX_UNDOABLE else []
            n = self.agent.forget(name)
            undo = self.trash.keep("forget", copies) if n else None
        if n == 0:
            raise self._no_label(name)
        return Forgotten(label=name, removed=n, undo=undo)

    def rename(self, label: str, new: str) -> Renamed:
        old, name = normalise_label(label), normalise_label(new)
        with self.lock:
            if self.agent.memory.count(old) == 0:
                raise self._no_label(old)
            moved = self.agent.rename(old, name)
            count = self.agent.memory.count(name)
        return Renamed(label=name, renamed_from=old, moved=moved, count=count, learned=count >= self.threshold)

    def import_archive(self, data: bytes) -> Imported:
        """Add the images of an ImageFolder zip; images already stored under the same label are skipped."""
        # an archive's images are decoded one at a time as the import takes them: one frame slot
        with self.lock, self.frame_slots:
            contents = read_imagefolder_zip(data)
            added, skipped = self.agent.import_frames(
                ((label, frame, f"web-import:{member}") for label, frame, member in contents.images),
                total=len(contents.images),
                desc="importing archive",
            )
            labels = self.agent.memory.labels()
        return Imported(added=added, skipped_duplicates=skipped, refused=contents.refused, labels=labels)

    # -- helpers
    def _reply(self, reply: Reply) -> ReplyOut:
        return ReplyOut.model_validate(
            {**reply.as_dict(), "example": ExampleOut.of(reply.example) if reply.example else None}
        )

    def _no_label(self, name: str) -> UnknownLabelError:
        return UnknownLabelError(f"There is no label {name!r}; GET /api/labels lists the labels.")
