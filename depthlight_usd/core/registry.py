"""Method registries: one per stage, mapping a method name to a function.

House style follows colour-science: one function per method, a registry
mapping names to them, and a dispatcher ``stage.compute(..., method=name)``.
Third-party methods join through the Python entry-point group
``depthlight_usd.<stage>`` (for example ``depthlight_usd.depth``): each entry
point names a callable with the stage's method signature.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata
from typing import Callable

from depthlight_usd.errors import UnknownMethodError


@dataclass(frozen=True)
class Method:
    name: str
    function: Callable
    description: str


class Registry:
    """Methods of one stage, looked up by name.

    Parameters
    ----------
    stage : str
        The stage's name, used in messages and in the entry-point group.
    default : str
        The method used when none is asked for.
    """

    def __init__(self, stage: str, default: str):
        self.stage = stage
        self.default = default
        self._methods: dict[str, Method] = {}
        self._plugins_loaded = False

    def register(self, name: str, description: str):
        """Decorator registering ``function`` under ``name``."""

        def decorate(function: Callable) -> Callable:
            self._methods[name] = Method(name, function, description)
            return function

        return decorate

    def _load_plugins(self) -> None:
        if self._plugins_loaded:
            return
        self._plugins_loaded = True
        for entry in metadata.entry_points(group=f"depthlight_usd.{self.stage}"):
            if entry.name not in self._methods:
                function = entry.load()
                doc = (function.__doc__ or "plugin method").strip().splitlines()[0]
                self._methods[entry.name] = Method(entry.name, function, doc)

    def names(self) -> list[str]:
        self._load_plugins()
        return sorted(self._methods)

    def get(self, name: str | None) -> Method:
        """The method called ``name`` (the default when None).

        Raises
        ------
        UnknownMethodError
            With the list of known names.
        """
        self._load_plugins()
        key = self.default if name is None else name
        if key not in self._methods:
            raise UnknownMethodError(
                f"unknown {self.stage} method {key!r}; known methods: {', '.join(self.names())}"
            )
        return self._methods[key]

    def methods(self) -> list[Method]:
        return [self._methods[n] for n in self.names()]
