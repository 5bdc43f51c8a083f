"""Alembic migrations of the store, run programmatically by :mod:`trunkplan.store.migrate`."""
