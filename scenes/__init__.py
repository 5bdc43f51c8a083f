"""Shipped robot files (``robots/*.yaml``), scene files (``*.yaml``) and meshes (``meshes/``).

This folder is package data of ``trunkplan``: code finds it through
:func:`trunkplan.locations.scenes_dir`, never through the working directory.
"""
