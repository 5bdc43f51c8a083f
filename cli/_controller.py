"""The controller a command drives: ``--controller URL`` or an embedded simulated controller.

Shared by ``trunkplan execute`` and ``trunkplan live`` (and ``trunkplan view --live``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


@contextlib.contextmanager
def controller_for(robot, url: str | None, start, *, realtime_priority: int | None,
                   fallback_start: bool = False) -> Iterator:
    """An unopened controller for ``url``, or (``url`` None) for an embedded simulated controller
    started at the posture ``start`` (n, 3) over a loopback socket and stopped on exit; ``sim://``
    (the simulator in this process) starts at ``start`` too.

    With ``fallback_start`` a ``start`` the simulator refuses (out of limits) starts it at its
    default posture instead (the caller's own checks say why). A bad URL raises
    :class:`trunkplan.formats.InputError` naming ``--controller``.
    """
    from trunkplan.formats import InputError
    from trunkplan.hardware.controller import check_url, controller_from_url
    from trunkplan.hardware.errors import LimitViolation
    from trunkplan.hardware.sim import SimulatorThread

    embedded = None
    try:
        if url is None:
            try:
                embedded = SimulatorThread(robot, start, realtime_priority=realtime_priority)
            except (LimitViolation, ValueError):
                if not fallback_start:
                    raise
                embedded = SimulatorThread(robot, realtime_priority=realtime_priority)
            embedded.start()
            url = embedded.url
        try:
            check_url(url)
        except ValueError as exc:
            raise InputError("--controller", None, str(exc).removeprefix("controller: ")) from None
        # the in-process simulator (sim://) starts where the embedded one would: at ``start``
        options = {"start": start, "realtime_priority": realtime_priority} \
            if url.startswith("sim://") and start is not None else {}
        try:
            controller = controller_from_url(url, robot, **options)
        except (LimitViolation, ValueError):
            if not (options and fallback_start):
                raise
            controller = controller_from_url(url, robot)
        yield controller
    finally:
        if embedded is not None:
            embedded.stop()


def live_query_of(scene, name: str | None, option: str, purpose: str, speed: float | None,
                  missing: tuple[str, str | None] | None = None):
    """The live query ``name`` of ``scene`` (its first live query when ``name`` is empty), with the
    ``--speed`` override checked; :class:`InputError` naming ``option`` (or ``--speed``) otherwise.
    ``purpose`` ends the wrong-mode message (e.g. "`trunkplan live` runs mode live"); ``missing``
    is the (source, field) named when the scene has no live query (default: ``option``)."""
    from trunkplan.formats import InputError
    from trunkplan.formats.scene import MAX_OBSTACLE_SPEED

    live = [q for q in scene.queries if q.mode == "live"]
    if name:
        try:
            query = scene.query(name)
        except KeyError as exc:
            raise InputError(option, None, exc.args[0]) from None
        if query.mode != "live":
            names = ", ".join(q.name for q in live) or "none"
            raise InputError(option, None, f"query {query.name!r} has mode {query.mode}; {purpose} "
                             f"(live queries: {names})")
    elif live:
        query = live[0]
    else:
        source, field = missing or (option, None)
        raise InputError(source, field, f"scene {scene.name!r} has no live query (mode: live)")
    if speed is not None and not 0 < speed <= MAX_OBSTACLE_SPEED:
        raise InputError("--speed", None, f"expected 0 < speed <= {MAX_OBSTACLE_SPEED} m/s, got {speed}")
    return query
