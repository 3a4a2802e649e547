"""One small registry type, used for the few-shot heads and the image encoders.

A registry maps a name to a factory (a class or a function). Built-in entries
may be *lazy*: the registry knows the name and the module that registers it,
and imports that module only when the name is first asked for, so listing the
names (``names()``, the CLI's help) imports nothing heavy (torch alone takes
about 2.5 s to import)::

    HEADS = Registry("head", UnknownHeadError, lazy={"matching": "fastvg.fewshot.matching"})

    @HEADS.register("prototype")
    class PrototypeHead: ...

    HEADS.get("prototype")        # the class
    HEADS.names()                 # every name, sorted, nothing imported
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Generic, TypeVar, overload

from fastvg.errors import FastvgError

F = TypeVar("F", bound=Callable[..., object])


class Registry(Generic[F]):
    """Names -> factories of one kind of component (``kind`` names it in error messages).

    error: the FastvgError subclass raised for an unknown name; lazy: names
    that built-in modules register, name -> module, imported on first use.
    """

    def __init__(self, kind: str, error: type[FastvgError], lazy: Mapping[str, str] | None = None) -> None:
        self.kind = kind
        self.error = error
        self._factories: dict[str, F] = {}
        self._lazy: dict[str, str] = dict(lazy or {})

    @overload
    def register(self, name: str) -> Callable[[F], F]: ...

    @overload
    def register(self, name: str, factory: F) -> F: ...

    def register(self, name: str, factory: F | None = None) -> F | Callable[[F], F]:
        """Register factory under name (replacing any earlier one); without factory, a class decorator.

        A class registered here gets ``name`` as its class attribute ``name``
        (set on that class only, so a subclass registered under its own name
        keeps its own).
        """
        if factory is None:
            return lambda f: self.register(name, f)
        if isinstance(factory, type):
            factory.name = name  # type: ignore[attr-defined]
        self._factories[name] = factory
        return factory

    def unregister(self, name: str) -> None:
        """Forget a registered name (tests that add temporary entries)."""
        self._factories.pop(name, None)

    def names(self) -> list[str]:
        """Every registered and lazily known name, sorted; imports nothing."""
        return sorted(set(self._factories) | set(self._lazy))

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and (name in self._factories or name in self._lazy)

    def get(self, name: str) -> F:
        """The factory registered under name (its module imported first if it is a lazy one).

        Raises ``error`` with the list of names when there is none.
        """
        if name not in self._factories and name in self._lazy:
            importlib.import_module(self._lazy[name])  # importing the module registers the name
        try:
            return self._factories[name]
        except KeyError:
            raise self.error(self.unknown(name)) from None

    def unknown(self, name: str) -> str:
        """The message for an unknown name: what was asked for and every name there is."""
        return f"Unknown {self.kind} {name!r}; choose one of: {', '.join(self.names())}."
