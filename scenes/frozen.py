"""Read-only configuration values: what a resolved plan hands on (:mod:`scenes.plan`).

:class:`Frozen` is a ``dict`` that refuses changes, so ``json.dumps``, ``==`` with plain
dicts, pickling to worker processes and ``copy.deepcopy`` all behave as for a dict, while
a module that tries to re-merge defaults into it fails at once. Lists become tuples.
"""
from __future__ import annotations

from typing import Any, NoReturn


class Frozen(dict):
    """A ``dict`` whose items cannot be set, deleted or updated."""

    __slots__ = ()

    def _refuse(self, *args: Any, **kwargs: Any) -> NoReturn:
        raise TypeError("a resolved configuration is read-only; resolve a new plan instead (scenes.plan.resolve)")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = __ior__ = _refuse  # type: ignore[assignment]

    def __reduce__(self) -> tuple[Any, ...]:
        return (Frozen, (dict(self),))

    def __deepcopy__(self, memo: dict[int, Any]) -> "Frozen":
        return self  # immutable all the way down: a copy would be the same value

    def __copy__(self) -> "Frozen":
        return self


def freeze(value: Any) -> Any:
    """``value`` with every dict made :class:`Frozen` and every list a tuple, recursively."""
    if isinstance(value, Frozen):
        return value
    if isinstance(value, dict):
        return Frozen({k: freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(freeze(v) for v in value)
    return value


def thaw(value: Any) -> Any:
    """The plain ``dict`` / ``list`` copy of a frozen value (for callers that edit it)."""
    if isinstance(value, dict):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [thaw(v) for v in value]
    return value
