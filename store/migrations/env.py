"""Alembic environment: trunkplan passes the connection in (no alembic.ini, no URL here)."""

from alembic import context

connection = context.config.attributes.get("connection")
if connection is None:
    raise RuntimeError("trunkplan's migrations run through `trunkplan db upgrade` (trunkplan.store.migrate)")

context.configure(connection=connection, target_metadata=None, render_as_batch=True)
with context.begin_transaction():
    context.run_migrations()
