"""The classifier interface that every few-shot head follows, and the head registry.

Heads follow scikit-learn's habits: ``fit(features, labels)`` returns self,
learned state ends in ``_``, nothing is computed in ``__init__``;
``predict_proba(features)`` gives (n, n_classes) rows with every entry in
[0, 1] and a sum of at most one, columns in the order of ``classes_`` (sorted).
A row may sum to less than one: the rest is the head's belief that the frame is
*none of these* labels (open set), which matters most when only one or two
labels are learned and a plain softmax would be sure of anything. Every head
accepts a ``seed`` keyword; heads that can add examples cheaply offer
``partial_fit(features, labels)`` and declare it (``supports_partial_fit``).
Heads see features, never pixels. The built-in heads derive from
:class:`HeadBase` (name from the registration, ``get_params`` / ``clone``,
NotFittedError before ``fit``); any object with ``fit``, ``predict_proba`` and
``classes_`` can be registered as a head.

Heads that can be saved implement ``get_state() -> (params, arrays)`` and a
``from_state(params, arrays)`` class method; :func:`save_head` and
:func:`load_head` write and read them as one ``.npz`` file (no pickle).
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar, Protocol, Self, runtime_checkable

import numpy as np

from fastvg.errors import FastvgError, NotFittedError, UnknownHeadError
from fastvg.fewshot.ops import check_fit_input, one_hot, open_set_proba  # noqa: F401  (re-exported)
from fastvg.registry import Registry


@runtime_checkable
class Head(Protocol):
    """A few-shot classifier over feature vectors (what the agent and the evaluations need of a head)."""

    classes_: np.ndarray

    def fit(self, features: np.ndarray, labels: Sequence[str]) -> Head: ...

    def predict_proba(self, features: np.ndarray) -> np.ndarray: ...


class HeadBase:
    """What the built-in heads share: their registry name, parameters, clone and declared abilities.

    name: set by the registration (``@register_head("prototype")``);
    supports_partial_fit: ``partial_fit(features, labels)`` adds examples to a
    fitted head (the agent then updates it in place instead of refitting);
    supports_save: ``get_state()`` / ``from_state()`` exist (:func:`save_head`).
    Subclasses call :meth:`check_fitted` first in ``predict_proba``, so a head
    used before ``fit`` raises NotFittedError rather than an AttributeError.
    """

    name: ClassVar[str] = "unregistered"
    supports_partial_fit: ClassVar[bool] = False
    supports_save: ClassVar[bool] = False
    classes_: np.ndarray

    def get_params(self) -> dict[str, Any]:
        """The constructor's arguments, read back from the attributes of the same names."""
        return constructor_params(self)

    def clone(self, **changes: Any) -> Self:
        """A new, unfitted head of the same type and parameters (with changes applied)."""
        return type(self)(**{**self.get_params(), **changes})

    def is_fitted(self) -> bool:
        """Whether fit() has been called (classes_ exists)."""
        return hasattr(self, "classes_")

    def check_fitted(self) -> None:
        """Raise NotFittedError unless fit() has been called."""
        if not self.is_fitted():
            raise NotFittedError(f"The {self.name} head has not been fitted yet; call fit(features, labels) first.")

    def fit(self, features: np.ndarray, labels: Sequence[str]) -> HeadBase:
        """Learn the support set; returns self."""
        raise NotImplementedError

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """(n, n_classes) confidences, columns in classes_ order (see the module docstring)."""
        raise NotImplementedError


def supports_partial_fit(head: object) -> bool:
    """Whether a head declares that partial_fit adds examples to it (heads not derived from HeadBase: no)."""
    return bool(getattr(type(head), "supports_partial_fit", False))


HeadFactory = Callable[..., Head]
#: Every head by name. Built-in heads are known by the module that registers them and imported only when
#: one of them is asked for: the Matching Networks need torch, whose import alone (~2.5 s) would double
#: the agent's cold start.
HEADS: Registry[HeadFactory] = Registry(
    "head",
    UnknownHeadError,
    lazy={
        "prototype": "fastvg.fewshot.prototypes",
        "lda": "fastvg.fewshot.prototypes",
        "matching": "fastvg.fewshot.matching",
        "matching-fce": "fastvg.fewshot.matching",
    },
)


def register_head(name: str, factory: HeadFactory | None = None) -> Any:
    """Make a head creatable by name; factory(**params) returns an unfitted Head.

    Without factory it is a class decorator: ``@register_head("prototype")``.
    """
    return HEADS.register(name) if factory is None else HEADS.register(name, factory)


def available_heads() -> list[str]:
    """Registered head names (built-in and added), sorted; imports nothing."""
    return HEADS.names()


def create_head(name: str, **params: object) -> Head:
    """A new, unfitted head of the given registered name."""
    return HEADS.get(name)(**params)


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
    if not getattr(type(head), "supports_save", False):
        raise FastvgError(f"The {head_name(head)} head cannot be saved; use matching, matching-fce or prototype.")
    params, arrays = head.get_state()  # type: ignore[attr-defined]
    path = Path(path).expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = json.dumps({"fastvg_head": 1, "name": head_name(head), "params": params})
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        payload: dict[str, Any] = {"__meta__": np.array(meta), **{k: np.asarray(v) for k, v in arrays.items()}}
        np.savez(f, **payload)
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
        raise FastvgError(
            f"{path} is not a saved fastvg head ({exc}); make one with `fastvg train-episodic`."
        ) from None
    name = meta.get("name")
    if not isinstance(name, str) or name not in HEADS:
        raise UnknownHeadError(f"{path} holds an unknown head {name!r}; choose one of: {', '.join(available_heads())}.")
    cls = HEADS.get(name)
    if not getattr(cls, "supports_save", False):
        raise FastvgError(f"The {name} head cannot be loaded from a file.")
    head: Head = cls.from_state(meta["params"], arrays)  # type: ignore[attr-defined]
    return head
