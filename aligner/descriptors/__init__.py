"""Pluggable descriptor extractors behind one interface (:class:`Extractor`).

``get_extractor("hog-paper")`` returns a ready extractor; ``available()`` lists the names
(aliases included: ``"hog"`` is the block-normalised ``"hog-blocks"``, see
:mod:`.hog`). New extractors register themselves with :func:`register`.
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .base import Extractor

_REGISTRY: dict[str, type[Extractor]] = {}
#: other names of registered extractors (old names kept working after a rename)
_ALIASES: dict[str, str] = {}


def register(cls: type[Extractor]) -> type[Extractor]:
    """Class decorator: make an extractor available under ``cls.name``."""
    if not cls.name:
        raise ValueError(f"{cls.__name__} has no name")
    _REGISTRY[cls.name] = cls
    return cls


def register_alias(alias: str, name: str) -> None:
    """Make ``alias`` another name of the registered extractor ``name``."""
    if name not in _REGISTRY:
        raise ValueError(f"cannot alias {alias!r} to unregistered extractor {name!r}")
    if alias in _REGISTRY:
        raise ValueError(f"alias {alias!r} is already an extractor's own name")
    _ALIASES[alias] = name


def canonical(name: str) -> str:
    """The registered name behind ``name`` (``"hog"`` -> ``"hog-blocks"``); unknown names pass through."""
    return _ALIASES.get(name, name)


def available() -> list[str]:
    """Names of the registered extractors and their aliases."""
    return sorted([*_REGISTRY, *_ALIASES])


def get_extractor(name: str | Extractor, conf: dict[str, Any] | None = None) -> Extractor:
    """An extractor by name (or the extractor itself, passed through)."""
    if isinstance(name, Extractor):
        return name
    key = canonical(name)
    if key not in _REGISTRY:
        raise ValueError(f"unknown descriptor {name!r}; available: {available()}")
    return _REGISTRY[key](conf)


def extract(images: np.ndarray, name: str | Extractor = "hog", conf: dict[str, Any] | None = None) -> np.ndarray:
    """Descriptors of a ``(n, H, W)`` uint8 stack with the named extractor."""
    return get_extractor(name, conf)(images)


def deviation_table() -> str:
    """Markdown: every registered extractor, its aliases, its source and its deviation from it."""
    lines = ["| descriptor | also called | source | deviation from the source |", "|---|---|---|---|"]
    for name in sorted(_REGISTRY):
        cls = _REGISTRY[name]
        aliases = ", ".join(a for a, n in sorted(_ALIASES.items()) if n == name)
        lines.append(f"| {name} | {aliases} | {cls.source} | {cls.deviation} |")
    return "\n".join(lines) + "\n"


def _import_builtin() -> None:
    # Every module of this folder registers its extractors on import: adding an
    # extractor is adding a file.
    import importlib
    import pkgutil

    for mod in pkgutil.iter_modules(__path__):
        if mod.name != "base":
            importlib.import_module(f"{__name__}.{mod.name}")


_import_builtin()

__all__ = ["Extractor", "register", "register_alias", "canonical", "available", "get_extractor", "extract",
           "deviation_table"]
