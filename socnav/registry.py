"""One registry type for every kind of plug-in: planners, crowd models, the robot's forecasters and metrics.

A `Registry` maps names to factories (classes or any callable). A name of the form ``package.module:Name`` (see
`is_plugin`) is not looked up but imported on demand: the registry imports ``package.module`` (from the working
directory or anywhere on sys.path), takes the attribute ``Name`` (dotted names allowed), calls it with the
registry's arguments (none for planners and crowds) and, when the registry has a protocol, checks that the result
implements it. Every failure is a ValueError that names the plug-in and says what was tried, e.g.
``plug-in planner 'my_planners:Strait': module 'my_planners' has no attribute 'Strait'``.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Callable
from typing import Any, Generic, TypeVar

T = TypeVar("T")


def is_plugin(name: str) -> bool:
    """True for a plug-in given by module path, ``package.module:Name``."""
    return ":" in name


def load_plugin(kind: str, spec: str, *, callable_only: bool = True) -> Any:
    """The class (or any callable) named by ``package.module:Name``. ValueError naming the module or the attribute
    when the import or the lookup fails. The working directory is put on sys.path (as `python -m` does) so a module
    next to the user's files is found by the `socnav` console script too."""
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr or ":" in attr:
        raise ValueError(f"plug-in {kind} '{spec}': expected 'package.module:Class'")
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.append(cwd)
    try:
        obj: object = importlib.import_module(module_name)
    except Exception as exc:  # ImportError, but also a SyntaxError or any error raised by the module's code
        raise ValueError(f"plug-in {kind} '{spec}': cannot import module '{module_name}' "
                         f"({type(exc).__name__}: {exc})") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"plug-in {kind} '{spec}': module '{module_name}' has no attribute '{attr}'")
        obj = getattr(obj, part)
    if callable_only and not callable(obj):
        raise ValueError(f"plug-in {kind} '{spec}': '{attr}' is not a class or callable")
    return obj


class Registry(Generic[T]):
    """Named factories of one kind of plug-in (see the module docstring).

    kind: what the registry holds, for messages ("planner", "crowd model"); protocol: a runtime-checkable Protocol
    the built objects must implement (None: no check); protocol_text: how that protocol reads in an error message.
    """

    def __init__(self, kind: str, protocol: type | None = None, protocol_text: str = "") -> None:
        self.kind = kind
        self.protocol = protocol
        self.protocol_text = protocol_text
        self._factories: dict[str, Callable[..., T]] = {}
        self._retired: dict[str, str] = {}

    def retire(self, old: str, message: str) -> None:
        """Make the former name `old` an error that says what to use instead (`message`, one sentence)."""
        self._retired[old] = message

    def register(self, name: str, factory: Callable[..., T]) -> None:
        """Add `factory` under `name`; ValueError for a duplicate name or a name with ':' (plug-in syntax)."""
        if name in self._factories:
            raise ValueError(f"{self.kind} '{name}' is already registered")
        if is_plugin(name) or not name:
            raise ValueError(f"{self.kind} name '{name}' must be non-empty and without ':' (plug-in syntax)")
        self._factories[name] = factory

    def names(self) -> list[str]:
        """Registered names, sorted."""
        return sorted(self._factories)

    def __contains__(self, name: object) -> bool:
        """Registered under `name` (plug-ins are not: see `error_for`)."""
        return name in self._factories

    def unknown(self, name: str) -> ValueError:
        if name in self._retired:
            return ValueError(f"{self.kind} '{name}' no longer exists: {self._retired[name]}")
        return ValueError(f"unknown {self.kind} '{name}' (registered: {', '.join(self.names())}; or a plug-in as "
                          "package.module:Class)")

    def factory(self, name: str) -> Callable[..., T]:
        """The factory of a registered name or of a plug-in; ValueError for an unknown name or a bad plug-in."""
        if is_plugin(name):
            return load_plugin(self.kind, name)
        try:
            return self._factories[name]
        except KeyError:
            raise self.unknown(name) from None

    def make(self, name: str, *args: Any) -> T:
        """A fresh object by registered name or plug-in module path, built with `args`. ValueError for an unknown
        name, a plug-in that cannot be loaded or built, or an object that does not implement the protocol."""
        factory = self.factory(name)
        if not is_plugin(name):
            return factory(*args)
        try:
            obj = factory(*args)
        except Exception as exc:
            how = "with no arguments" if not args else f"with {len(args)} argument(s)"
            raise ValueError(f"plug-in {self.kind} '{name}': calling it {how} failed "
                             f"({type(exc).__name__}: {exc})") from None
        if self.protocol is not None and not isinstance(obj, self.protocol):
            raise ValueError(f"plug-in {self.kind} '{name}': {type(obj).__name__} does not implement the "
                             f"{self.protocol.__name__} protocol ({self.protocol_text})")
        return obj

    def error_for(self, name: str) -> str:
        """'' when `name` can be built (registered, or a plug-in that loads and builds), else why not."""
        if name in self._factories:
            return ""
        if not is_plugin(name):
            return str(self.unknown(name))
        try:
            self.make(name)
        except ValueError as e:
            return str(e)
        return ""


__all__ = ["Registry", "is_plugin", "load_plugin"]
