"""trunkplan: obstacle-aware redundancy planning for multi-section continuum manipulators.

The distribution installs this one top-level package. Its subpackages, and the direction
their imports flow (see docs/ARCHITECTURE.md)::

    kinematics  <-  formats  <-  {planner, hardware}  <-  service  <-  {cli, viewer}

``trunkplan.kinematics`` is pure constant-curvature math (numpy only); ``trunkplan.scenes``
holds the shipped robots, scenes and meshes as package data (found through
:mod:`trunkplan.locations`).
"""

__version__ = "0.2.0"
