"""Stand-ins for modules a library imports at its top but a command never uses (ARCHITECTURE.md §8).

While such a library is imported, :func:`stand_ins` puts light module objects into ``sys.modules``
in place of modules that are not imported yet, and takes them out again right after: the library
binds the stand-ins (or, with ``from module import name``, :class:`DeferredName` objects), and the
real module is imported the first time one of them is used. Standard library only.
"""

from __future__ import annotations

import contextlib
import importlib
import sys
import types
from collections.abc import Iterator


def real_module(name: str) -> types.ModuleType:
    """The module ``name`` itself: where a stand-in still holds its place (used while the import it
    was put in for runs), the stand-ins on its dotted path make way for the real modules for good."""
    parts = name.split(".")
    for i in range(1, len(parts) + 1):
        prefix = ".".join(parts[:i])
        if isinstance(sys.modules.get(prefix), Deferred):
            del sys.modules[prefix]
    return importlib.import_module(name)


#: What the import system and introspection probe on a module: a stand-in answers these itself
#: (not there), so a probe does not import the real module at an unexpected time.
PROBED = frozenset({"__path__", "__file__", "__spec__", "__loader__", "__package__", "__cached__",
                    "__builtins__", "__wrapped__"})


class Deferred(types.ModuleType):
    """Stands in for a module: the real module is imported on first use of an attribute."""

    def __getattr__(self, attr: str):
        if attr in PROBED:
            raise AttributeError(attr)
        return getattr(real_module(self.__name__), attr)


class DeferredName:
    """What ``from module import name`` binds while ``module`` is a :class:`DeferredNames`
    stand-in: the real ``module.name`` is imported when it is called or an attribute of it is read."""

    def __init__(self, module: str, name: str) -> None:
        self._where = (module, name)

    def _real(self):
        module, name = self._where
        return getattr(real_module(module), name)

    def __call__(self, *args, **kwargs):
        return self._real()(*args, **kwargs)

    def __getattr__(self, attr: str):
        if attr.startswith("__") or attr == "_where":
            raise AttributeError(attr)
        return getattr(self._real(), attr)

    def __repr__(self) -> str:
        return f"<deferred {'.'.join(self._where)}>"


class DeferredNames(Deferred):
    """A stand-in whose every name is a :class:`DeferredName`, so ``from module import name``
    does not import the module."""

    def __getattr__(self, attr: str):
        if attr.startswith("__"):
            raise AttributeError(attr)
        return DeferredName(self.__name__, attr)


@contextlib.contextmanager
def stand_ins(modules: dict[str, types.ModuleType]) -> Iterator[None]:
    """Put the stand-ins ``modules`` into ``sys.modules`` where the real module is not imported yet
    (each a child attribute of its parent stand-in), and take out again what is still a stand-in."""
    placed = {name: mod for name, mod in modules.items() if name not in sys.modules}
    for name, mod in placed.items():
        parent, _, child = name.rpartition(".")
        if parent in placed:
            setattr(placed[parent], child, mod)
        sys.modules[name] = mod
    try:
        yield
    finally:
        for name, stand_in in placed.items():
            if sys.modules.get(name) is stand_in:
                del sys.modules[name]
