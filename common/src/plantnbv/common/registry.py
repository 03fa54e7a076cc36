"""A tiny registry of implementations by kind: arm drivers, cameras, ...

A node picks its driver by a configured name (``--arm sim``, ``--camera replay``) and never
branches on that name itself. Each implementation registers under its kind with a class
decorator, the way LeRobot's ``CameraConfig.register_subclass`` names camera configs::

    ARMS = Registry("arm")

    @ARMS.register("sim")
    class SimWAM(Arm): ...

    arm = ARMS.create("sim", q0_rad=q0)

An implementation whose module needs an optional SDK is *declared* by module path instead
(:meth:`Registry.declare`); its module is imported only when that kind is created, and registers
itself on import.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any, Generic, TypeVar

from plantnbv.common.errors import ConfigError

T = TypeVar("T")


class RegistryError(ConfigError):
    """An unknown kind was asked for, or a kind was registered twice."""


class Registry(Generic[T]):
    """Named factories of one family (e.g. ``Registry("arm")``).

    Args:
        family: what the registry holds, used in error messages ("arm", "camera").
    """

    def __init__(self, family: str) -> None:
        self.family = family
        self._classes: dict[str, type[T]] = {}
        self._lazy: dict[str, str] = {}

    def register(self, kind: str) -> Callable[[type], type]:
        """Class decorator: register the class under ``kind`` (and set its ``kind`` attribute).

        Raises:
            RegistryError: ``kind`` is empty or already registered to another class.
        """
        if not isinstance(kind, str) or not kind:
            raise RegistryError(f"{self.family} kind must be a non-empty string, got {kind!r}")

        def decorator(cls: type) -> type:
            known = self._classes.get(kind)
            if known is not None and known is not cls:
                raise RegistryError(
                    f"{self.family} kind {kind!r} is already registered to {known.__qualname__}"
                )
            self._classes[kind] = cls
            self._lazy.pop(kind, None)
            cls.kind = kind
            return cls

        return decorator

    def declare(self, kind: str, module: str) -> None:
        """Declare ``kind`` as provided by ``module``, imported on first :meth:`create`.

        The module must register the kind when imported.
        """
        if kind not in self._classes:
            self._lazy[kind] = module

    def kinds(self) -> tuple[str, ...]:
        """All kinds, registered or declared, sorted."""
        return tuple(sorted({*self._classes, *self._lazy}))

    def __contains__(self, kind: object) -> bool:
        return kind in self._classes or kind in self._lazy

    def get(self, kind: str) -> type[T]:
        """The class registered under ``kind`` (importing its module if it was declared).

        Raises:
            RegistryError: unknown kind, or a declared module that did not register it.
        """
        cls = self._classes.get(kind)
        if cls is not None:
            return cls
        module = self._lazy.get(kind)
        if module is None:
            raise RegistryError(
                f"unknown {self.family} kind {kind!r}; known: {', '.join(self.kinds()) or 'none'}"
            )
        importlib.import_module(module)
        cls = self._classes.get(kind)
        if cls is None:
            raise RegistryError(f"{self.family} kind {kind!r}: module {module} did not register it")
        return cls

    def create(self, kind: str, **config: Any) -> T:
        """Construct the implementation registered under ``kind`` with ``config`` as keywords.

        Raises:
            RegistryError: unknown kind.
        """
        return self.get(kind)(**config)
