"""Scenes, trunk-tube collision (python-fcl, trimesh), OMPL planning, time parameterization."""
