"""The API's request and response bodies (pydantic), so /docs shows every answer's fields.

Field names and shapes are the API's contract with the page (static/app.js) and other clients;
the service builds these, the routes return them, the WebSocket sends their JSON.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from fastvg.dialogue.policy import Prediction
from fastvg.grounding import Detection
from fastvg.memory.store import Example


class ErrorOut(BaseModel):
    """Every refusal: a short machine-readable kind and a message that says what to do."""

    error: str = Field(description="short name, e.g. invalid_image, no_label, too_large")
    message: str = Field(description="what was wrong and what to do, for a person")


class PredictionOut(BaseModel):
    label: str
    score: float = Field(description="confidence in [0, 1]: the memory's own estimate that the label is right")
    tier: str | None = Field(
        default=None, description="the dialogue's wording of that confidence: sure, likely, unsure or unknown"
    )

    @classmethod
    def of(cls, p: Prediction, tier: str | None = None) -> PredictionOut:
        return cls(label=p.label, score=float(p.score), tier=tier if tier is not None else p.tier)


class Predictions(BaseModel):
    """Scores of every learned label, best first (empty while nothing is learned)."""

    predictions: list[PredictionOut]
    text: str | None = Field(
        default=None,
        description="the best guess in the chat's words, without its question "
        '("This is an apple."); absent while nothing is learned',
    )


class ExampleOut(BaseModel):
    """One stored example; ``image`` is relative to the memory folder, ``image_url`` serves its PNG."""

    id: int
    uid: str
    label: str
    image: str
    sha256: str
    width: int
    height: int
    created: float
    source: str
    image_url: str

    @classmethod
    def of(cls, ex: Example) -> ExampleOut:
        return cls(
            id=ex.id,
            uid=ex.uid,
            label=ex.label,
            image=ex.image,
            sha256=ex.image_sha256,
            width=ex.width,
            height=ex.height,
            created=ex.created,
            source=ex.source,
            image_url=f"/api/examples/{ex.id}/image",
        )


class StatusOut(BaseModel):
    version: str
    encoder: str
    head: str
    threshold: int = Field(description="examples a label needs to be learned")
    labels: int = Field(description="how many labels the memory holds")
    max_image_bytes: int
    camera: str | None = Field(description="the server camera, when it has one")
    tiers: dict[str, float | None] = Field(
        default_factory=dict, description="lowest confidence of each tier (sure, likely, unsure)"
    )


class LabelOut(BaseModel):
    label: str
    name: str = Field(description="the label as the agent says it")
    count: int
    learned: bool
    thumbnail: str = Field(description="URL of the label's first example")


class LabelsOut(BaseModel):
    labels: list[LabelOut]
    threshold: int


class Taught(BaseModel):
    """An example stored by POST /api/examples."""

    example: ExampleOut
    label: str
    count: int
    learned: bool
    text: str = Field(description="what the agent says about it")
    actions: list[str]


class LabelExamples(BaseModel):
    label: str
    count: int
    examples: list[ExampleOut]


UNDO_FIELD = "token for POST /api/undo/{token}, which puts the removed examples back (until the next teaching)"


class Removed(BaseModel):
    removed: ExampleOut
    label: str
    count: int
    learned: bool
    undo: str | None = Field(default=None, description=UNDO_FIELD)


class Forgotten(BaseModel):
    label: str
    removed: int = Field(description="how many examples were forgotten")
    undo: str | None = Field(default=None, description=UNDO_FIELD)


class Restored(BaseModel):
    """What POST /api/undo/{token} put back."""

    restored: int = Field(description="how many examples were stored again")
    what: str = Field(description="the removal undone: forget, remove, undo or forget_all")
    labels: list[str] = Field(description="the labels they were stored under")
    counts: dict[str, int] = Field(description="every label and its number of examples now")


class RenameIn(BaseModel):
    label: str = Field(max_length=200, description="the new name (merged into it when it exists)")


class Renamed(BaseModel):
    label: str
    renamed_from: str
    moved: int
    count: int
    learned: bool


class ReplyOut(BaseModel):
    """One turn of the tutor dialogue (the Python API's ``Reply.as_dict()``).

    Fields the Reply gains later pass through unchanged (extra="allow").
    """

    model_config = ConfigDict(extra="allow")

    text: str
    intent: str
    label: str | None = None
    confidence: float | None = None
    actions: list[str] = []
    predictions: list[PredictionOut] = []
    example: ExampleOut | None = None
    done: bool = False
    awaiting: str | None = Field(
        default=None,
        description="what the dialogue waits for now: confirm (yes / no), "
        "label (a name), forget_all (yes / no) or null",
    )
    undo: str | None = Field(default=None, description=UNDO_FIELD)


class DetectionOut(BaseModel):
    """One learned object found in the image."""

    label: str
    score: float = Field(description="confidence in [0, 1] of the label on the region's crop")
    box: list[int] = Field(description="[x0, y0, x1, y1] in pixels of the image sent (x1, y1 exclusive)")
    tier: str | None = Field(None, description="the dialogue's tier of the score: sure, likely or unsure")

    @classmethod
    def of(cls, d: Detection) -> DetectionOut:
        return cls(label=d.label, score=float(d.score), box=[int(v) for v in d.box], tier=d.tier)


class Detections(BaseModel):
    """Learned objects found in an image, best first (empty when none is there)."""

    detections: list[DetectionOut]


class Imported(BaseModel):
    added: int
    skipped_duplicates: int
    refused: list[str] = Field(description="members that were not imported, each with the reason")
    labels: dict[str, int] = Field(description="every label and its number of examples after the import")


#: What each error status of the API means (the body is always ErrorOut).
ERROR_STATUSES = {
    400: "an image, label or zip that cannot be used",
    401: "no or wrong access token",
    403: "a page of another site, or a Host this server does not serve",
    404: "no such label, example or camera",
    410: "an undo that has expired (the next example was stored)",
    413: "an upload over the size limit",
    422: "a field missing, empty or not valid",
    429: "too much at once: try again when the answer before has come",
    503: "the server camera gives no frame",
}


def error_responses(*statuses: int) -> dict[int | str, dict[str, object]]:
    """OpenAPI ``responses`` for these error statuses, each with the ErrorOut body."""
    return {s: {"model": ErrorOut, "description": ERROR_STATUSES[s]} for s in statuses}
