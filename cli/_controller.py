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
    started at the posture ``start`` (n, 3) over a loopback socket and stopped on exit.

    With ``fallback_start`` a ``start`` the simulator refuses (out of limits) starts it at its
    default posture instead (the caller's own checks say why). A bad URL raises
    :class:`trunkplan.formats.InputError` naming ``--controller``.
    """
    from trunkplan.formats import InputError
    from trunkplan.hardware.controller import controller_from_url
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
            controller = controller_from_url(url, robot)
        except ValueError as exc:
            raise InputError("--controller", None, str(exc).removeprefix("controller: ")) from None
        yield controller
    finally:
        if embedded is not None:
            embedded.stop()
