"""Pluggable descriptor extractors behind one interface (:class:`Extractor`).

``get_extractor("hog-paper")`` returns a ready extractor; ``available()`` lists the names
(aliases included: ``"hog"`` is the block-normalised ``"hog-blocks"``, see :mod:`.hog`).

Adding your own descriptor, without editing this project:

- in Python, ``register("mine", fn)`` with ``fn(images, **conf) -> (n, D)`` float array
  (``images``: ``(n, H, W)`` grey uint8 at the working size), optionally
  ``default_conf={...}`` (the options ``fn`` accepts); or ``@register`` on an
  :class:`Extractor` subclass;
- from an installed package, an entry point in the group ``placematch.descriptors``
  (``[project.entry-points."placematch.descriptors"] mine = "mypkg.vpr:describe"``) naming
  such a function or class; it is loaded the first time a name is looked up, so
  ``placematch align --descriptor mine`` and ``gym.make("PlaceMatch-v0", descriptor="mine")``
  find it.

Learned descriptors that need colour frames or a GPU are better computed elsewhere and
given as ``--features FILE.npy`` (:mod:`aligner.features`).
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .base import Extractor

_REGISTRY: dict[str, type[Extractor]] = {}
#: entry-point group scanned for third-party descriptors
ENTRY_POINT_GROUP = "placematch.descriptors"
_entry_points_loaded = False
#: other names of registered extractors (old names kept working after a rename)
_ALIASES: dict[str, str] = {}


def register(
    cls_or_name: type[Extractor] | str,
    fn: Callable[..., np.ndarray] | type[Extractor] | None = None,
    *,
    default_conf: dict[str, Any] | None = None,
    binary: bool = False,
) -> Any:
    """Make an extractor available by name.

    ``@register`` on an :class:`Extractor` subclass uses ``cls.name``;
    ``register("name", fn, default_conf=...)`` wraps a function ``fn(images, **conf)``
    (or registers an Extractor subclass under ``name``). Returns what was registered.
    """
    if isinstance(cls_or_name, type):
        if not cls_or_name.name:
            raise ValueError(f"{cls_or_name.__name__} has no name")
        _REGISTRY[cls_or_name.name] = cls_or_name
        return cls_or_name
    name = cls_or_name
    if not isinstance(name, str) or not name:
        raise ValueError(f"a descriptor name must be a non-empty string, got {name!r}")
    if isinstance(fn, type) and issubclass(fn, Extractor):
        _REGISTRY[name] = type(fn.__name__, (fn,), {"name": name})
        return _REGISTRY[name]
    if not callable(fn):
        raise ValueError(f"register({name!r}, fn): fn must be a function images -> (n, D) or an Extractor class")
    _REGISTRY[name] = _function_extractor(name, fn, dict(default_conf or {}), binary)
    return _REGISTRY[name]


def _function_extractor(name: str, fn: Callable[..., np.ndarray], conf: dict[str, Any], binary: bool) -> type[Extractor]:
    def _extract(self: Extractor, images: np.ndarray) -> np.ndarray:
        out = np.asarray(fn(images, **self.conf))
        if out.ndim != 2 or len(out) != len(images):
            raise ValueError(f"descriptor {name!r} returned shape {out.shape} for {len(images)} frames; "
                             "it must return (frames, D)")
        return out

    return type(f"FunctionExtractor_{name}", (Extractor,),
                {"name": name, "default_conf": conf, "binary": binary, "_extract": _extract,
                 "__doc__": getattr(fn, "__doc__", None)})


def _load_entry_points() -> None:
    """Register the descriptors that installed packages declare (once; a broken one is a warning)."""
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    import warnings
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in _REGISTRY:
            continue
        try:
            register(ep.name, ep.load())
        except Exception as e:  # a third-party plugin must not break the built-in descriptors
            warnings.warn(f"descriptor entry point {ep.name!r} ({ep.value}) cannot be loaded: {e}", stacklevel=2)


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


def known(name: str) -> bool:
    """``name`` is a registered extractor or alias; the installed packages' entry points are
    read (~25 ms: importlib.metadata) only for a name not built in."""
    if name in _REGISTRY or name in _ALIASES:
        return True
    _load_entry_points()
    return name in _REGISTRY or name in _ALIASES


def available() -> list[str]:
    """Names of the registered extractors (built-in, registered, from entry points) and their aliases."""
    _load_entry_points()
    return sorted([*_REGISTRY, *_ALIASES])


def get_extractor(name: str | Extractor, conf: dict[str, Any] | None = None) -> Extractor:
    """An extractor by name (or the extractor itself, passed through)."""
    if isinstance(name, Extractor):
        return name
    key = canonical(name)
    if key not in _REGISTRY:
        _load_entry_points()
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

__all__ = ["ENTRY_POINT_GROUP", "Extractor", "register", "register_alias", "canonical", "available", "get_extractor",
           "extract", "deviation_table"]
