"""FastAPI planning service and the ``trunkplan`` command line."""
