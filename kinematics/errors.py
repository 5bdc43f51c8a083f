"""Exceptions of the kinematics package. All are ``ValueError`` subclasses."""


class KinematicsError(ValueError):
    """Base class: an input the kinematics cannot map to a posture."""


class UnreachableError(KinematicsError):
    """The requested point or tip cannot be reached by the given geometry."""


class RedundancyOutOfBounds(KinematicsError):
    """A redundancy parameter (r1, r_k) lies outside its feasible interval (eq. 4)."""
