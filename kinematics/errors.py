"""Exceptions of the kinematics package. All are ``ValueError`` subclasses.

Each carries ``field``: the argument it is about (``tip``, ``links``, ``r1``, ``direction``,
``endpoints[2]`` …), or None when it is about no single argument. The message starts with the
same name where there is one; callers (the service's problem documents) read the attribute,
never the message.
"""

from __future__ import annotations


class KinematicsError(ValueError):
    """Base class: an input the kinematics cannot map to a posture; ``field`` names the argument."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field

    def __reduce__(self):  # survive pickling (planning workers, parallel attempts) with the field
        return (_rebuild, (type(self), str(self), self.__dict__))


def _rebuild(cls, message: str, state: dict):
    exc = cls.__new__(cls)
    ValueError.__init__(exc, message)
    exc.__dict__.update(state)
    return exc


class UnreachableError(KinematicsError):
    """The requested point or tip cannot be reached by the given geometry."""


class RedundancyOutOfBounds(KinematicsError):
    """A redundancy parameter (r1, r_k) lies outside its feasible interval (eq. 4)."""
