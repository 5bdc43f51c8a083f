"""The checker cache: one trunk checker per scene object, kept for reuse.

Building a :class:`~planner.collision.TrunkChecker` costs milliseconds to seconds (fcl objects,
obstacle meshes, the compiled kernels' first run), so plans in the same scene share one.
"""

from __future__ import annotations

from collections import OrderedDict

#: Scenes whose trunk checkers the default cache keeps [-].
CACHE_SIZE = 8


class CheckerCache:
    """The trunk checkers of the ``size`` most recently used scenes, least recently used dropped first.

    Keyed by the scene object; the cache holds the scene too, so its id cannot be reused while cached.
    A checker moves its own fcl objects on every query: share a cache between threads only with care.
    """

    def __init__(self, size: int = CACHE_SIZE) -> None:
        self.size = size
        self._items: OrderedDict[int, tuple] = OrderedDict()

    def get(self, scene):
        """The trunk checker of ``scene``, built on first use."""
        key = id(scene)
        if key in self._items:
            self._items.move_to_end(key)
        else:
            from .collision import TrunkChecker

            self._items[key] = (scene, TrunkChecker(scene.robot, scene.obstacles))
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return self._items[key][1]

    def clear(self) -> None:
        self._items.clear()

    def __len__(self) -> int:
        return len(self._items)


_DEFAULT = CheckerCache()


def checker_for(scene):
    """The trunk checker of a scene from the process's default cache (plans without a checker of their own)."""
    return _DEFAULT.get(scene)
