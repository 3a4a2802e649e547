"""The classifier interface that every few-shot head follows, and the head registry.

Heads follow scikit-learn's habits: ``fit(features, labels)`` returns self,
learned state ends in ``_``, nothing is computed in ``__init__``;
``predict_proba(features)`` gives (n, n_classes) rows with every entry in
[0, 1] and a sum of at most one, columns in the order of ``classes_`` (sorted).
A row may sum to less than one: the rest is the head's belief that the frame is
*none of these* labels (open set), which matters most when only one or two
labels are learned and a plain softmax would be sure of anything. Every head
accepts a ``seed`` keyword; heads that can add examples cheaply offer
``partial_fit(features, labels)``. Heads see features, never pixels.

Heads that can be saved implement ``get_state() -> (params, arrays)`` and a
``from_state(params, arrays)`` class method; :func:`save_head` and
:func:`load_head` write and read them as one ``.npz`` file (no pickle).
"""
from __future__ import annotations

import importlib
import inspect
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from fastvg.errors import FastvgError, UnknownHeadError


@runtime_checkable
class Head(Protocol):
    """A few-shot classifier over feature vectors."""

    classes_: np.ndarray

    def fit(self, features: np.ndarray, labels: Sequence[str]) -> Head: ...

    def predict_proba(self, features: np.ndarray) -> np.ndarray: ...


HeadFactory = Callable[..., Head]
_REGISTRY: dict[str, HeadFactory] = {}
#: Built-in heads by the module that registers them, imported only when one of its heads is asked for:
#: the Matching Networks need torch, whose import alone (~2.5 s) would double the agent's cold start.
_BUILTIN_MODULES = {"prototype": "fastvg.fewshot.prototypes", "lda": "fastvg.fewshot.prototypes",
                    "matching": "fastvg.fewshot.matching", "matching-fce": "fastvg.fewshot.matching"}


def register_head(name: str, factory: HeadFactory) -> None:
    """Make a head creatable by name; factory(**params) returns an unfitted Head."""
    _REGISTRY[name] = factory


def available_heads() -> list[str]:
    """Registered head names (built-in and added), sorted; imports nothing."""
    return sorted(set(_REGISTRY) | set(_BUILTIN_MODULES))


def create_head(name: str, **params: object) -> Head:
    """A new, unfitted head of the given registered name."""
    if not _registered(name):
        raise UnknownHeadError(f"Unknown head {name!r}; choose one of: {', '.join(available_heads())}.")
    return _REGISTRY[name](**params)


def _registered(name: str) -> bool:
    """Whether a head of this name can be created, importing its built-in module first if need be."""
    if name not in _REGISTRY and name in _BUILTIN_MODULES:
        importlib.import_module(_BUILTIN_MODULES[name])  # importing the module registers its heads
    return name in _REGISTRY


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


def open_set_proba(logits: np.ndarray, none_logit: float | None) -> np.ndarray:
    """Softmax over the labels plus an implicit "none of these" column, which is then dropped.

    logits: (n, n_classes). With none_logit None this is a plain softmax (rows
    sum to one); otherwise each row sums to 1 - P(none), so a single learned
    label is no longer certain of everything.
    """
    z = np.asarray(logits, dtype=np.float64)
    if none_logit is None:
        top = z.max(axis=1, keepdims=True)
        e = np.exp(z - top)
        return (e / e.sum(axis=1, keepdims=True)).astype(np.float32)
    top = np.maximum(z.max(axis=1, keepdims=True), none_logit)
    e = np.exp(z - top)
    rest = np.exp(none_logit - top)
    return (e / (e.sum(axis=1, keepdims=True) + rest)).astype(np.float32)


def head_name(head: object) -> str:
    """The registry name a head instance was created under (its ``name`` attribute)."""
    name = getattr(head, "name", None)
    if not isinstance(name, str):
        raise FastvgError(f"{type(head).__name__} has no registry name; it cannot be saved.")
    return name


def constructor_params(head: object) -> dict[str, object]:
    """The arguments of the head's constructor, read back from its attributes of the same names.

    What ``get_state`` saves as parameters: derived from the signature, so a new
    constructor parameter is saved without being listed a second time.
    """
    names = [p for p in inspect.signature(type(head).__init__).parameters if p != "self"]
    return {name: getattr(head, name) for name in names}


def save_head(head: object, path: str | Path) -> Path:
    """Write a head (its parameters, learned weights and, if fitted, its support) to one .npz file."""
    getter = getattr(head, "get_state", None)
    if getter is None:
        raise FastvgError(f"The {head_name(head)} head cannot be saved; use matching, matching-fce or prototype.")
    params, arrays = getter()
    path = Path(path).expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = json.dumps({"fastvg_head": 1, "name": head_name(head), "params": params})
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, __meta__=np.array(meta), **{k: np.asarray(v) for k, v in arrays.items()})
    tmp.replace(path)
    return path


def load_head(path: str | Path) -> Head:
    """A head saved by :func:`save_head`, in the state it was saved in."""
    path = Path(path).expanduser()
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["__meta__"]))
            arrays = {k: data[k] for k in data.files if k != "__meta__"}
    except (OSError, KeyError, ValueError) as exc:
        raise FastvgError(f"{path} is not a saved fastvg head ({exc}); make one with `fastvg train-episodic`.") from None
    name = meta.get("name")
    if not isinstance(name, str) or not _registered(name):
        raise UnknownHeadError(f"{path} holds an unknown head {name!r}; choose one of: {', '.join(available_heads())}.")
    factory = _REGISTRY[name]
    cls = factory if isinstance(factory, type) else None
    if cls is None or not hasattr(cls, "from_state"):
        raise FastvgError(f"The {name} head cannot be loaded from a file.")
    return cls.from_state(meta["params"], arrays)
