"""/api/labels: the labels the agent knows, their examples, renaming and forgetting."""

from __future__ import annotations

from fastapi import APIRouter

from fastvg.interfaces.web.deps import Service
from fastvg.interfaces.web.schemas import (
    Forgotten,
    LabelExamples,
    LabelsOut,
    Renamed,
    RenameIn,
    error_responses,
)

router = APIRouter(prefix="/api/labels", tags=["labels"], responses=error_responses(404, 422))


@router.get("", summary="Known labels with their number of examples and whether they are learned")
def labels(service: Service) -> LabelsOut:
    return service.labels()


@router.get("/{label}/examples", summary="Every stored example of a label")
def label_examples(service: Service, label: str) -> LabelExamples:
    return service.examples(label)


@router.patch("/{label}", summary="Rename a label (merging into the new name if it exists)")
def rename_label(service: Service, label: str, body: RenameIn) -> Renamed:
    return service.rename(label, body.label)


@router.delete("/{label}", summary="Forget every example of a label")
def forget_label(service: Service, label: str) -> Forgotten:
    return service.forget(label)
