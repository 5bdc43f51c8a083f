"""Exception hierarchy of the hardware package (after python-can).

Everything a controller backend or the executor raises derives from :class:`ControllerError`,
so a caller can catch one type and still tell the cases apart.
"""

from __future__ import annotations


class ControllerError(Exception):
    """Base of every hardware error."""


class ConnectionLost(ControllerError):
    """The link to the controller broke (peer closed, reset, send timed out, no feedback)."""


class HandshakeError(ControllerError):
    """The controller is not the robot we were told to drive (name or actuator count differ)."""


class ProtocolError(ControllerError):
    """A frame was malformed, out of order, of another version or failed its checksum.

    code : str — the fault code sent back to the peer (see :mod:`hardware.protocol`)
    """

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class LimitViolation(ControllerError, ValueError):
    """A setpoint outside actuator, pressure or section limits; it was not sent."""


class ControllerFault(ControllerError):
    """The controller reported a fault (it holds its posture and acts on nothing more).

    code : str — the controller's fault code, e.g. ``LIMIT`` or ``WATCHDOG``
    """

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"controller fault {code}: {message}")
        self.code = code
        self.message = message


class WatchdogTimeout(ControllerFault):
    """The controller's watchdog fired: it got no setpoint in time and now holds (code ``WATCHDOG``)."""
