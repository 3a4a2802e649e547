"""The classifier interface that every few-shot head follows, and the head registry.

Heads follow scikit-learn's habits: ``fit(features, labels)`` returns self,
learned state ends in ``_``, nothing is computed in ``__init__``;
``predict_proba(features)`` gives (n, n_classes) rows that sum to one, columns
in the order of ``classes_``. Heads see features, never pixels.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from fastvg.errors import UnknownHeadError


@runtime_checkable
class Head(Protocol):
    """A few-shot classifier over feature vectors."""

    classes_: np.ndarray

    def fit(self, features: np.ndarray, labels: Sequence[str]) -> "Head": ...

    def predict_proba(self, features: np.ndarray) -> np.ndarray: ...


HeadFactory = Callable[..., Head]
_REGISTRY: dict[str, HeadFactory] = {}


def register_head(name: str, factory: HeadFactory) -> None:
    """Make a head creatable by name; factory(**params) returns an unfitted Head."""
    _REGISTRY[name] = factory


def available_heads() -> list[str]:
    """Registered head names, sorted."""
    _load_builtin_heads()
    return sorted(_REGISTRY)


def create_head(name: str, **params: object) -> Head:
    """A new, unfitted head of the given registered name."""
    _load_builtin_heads()
    if name not in _REGISTRY:
        raise UnknownHeadError(f"Unknown head {name!r}; choose one of: {', '.join(sorted(_REGISTRY))}.")
    return _REGISTRY[name](**params)


def _load_builtin_heads() -> None:
    # importing the modules registers their heads; done lazily so that
    # importing fastvg stays cheap
    from fastvg.fewshot import matching  # noqa: F401


def check_fit_input(features: np.ndarray, labels: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate fit() input; return float32 features, the sorted classes and each row's class index."""
    x = np.asarray(features, dtype=np.float32)
    if x.ndim != 2:
        raise ValueError(f"features must be (n, dim), got shape {x.shape}")
    y = np.asarray(list(labels))
    if y.shape[0] != x.shape[0]:
        raise ValueError(f"{x.shape[0]} feature rows but {y.shape[0]} labels")
    if x.shape[0] == 0:
        raise ValueError("cannot fit a head on an empty support set")
    classes, index = np.unique(y, return_inverse=True)
    return x, classes, index.astype(np.int64)


def one_hot(index: np.ndarray, n_classes: int) -> np.ndarray:
    """(n, n_classes) float32 one-hot matrix of class indices."""
    out = np.zeros((index.shape[0], n_classes), dtype=np.float32)
    out[np.arange(index.shape[0]), index] = 1.0
    return out
