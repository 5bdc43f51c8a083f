"""The tables at the newest schema revision (SQLAlchemy Core).

The migrations in ``migrations/versions`` create exactly this; they do not import it (a
migration describes its own revision, not the current one). ``tests/store`` checks that
an upgraded database and this metadata agree.
"""

from __future__ import annotations

import sqlalchemy as sa

metadata = sa.MetaData()

# a rowid alias in SQLite (fast appends), a 64-bit identity in PostgreSQL
BigId = sa.BigInteger().with_variant(sa.Integer(), "sqlite")

scene_revisions = sa.Table(
    "scene_revisions", metadata,
    sa.Column("name", sa.String(200), primary_key=True),
    sa.Column("revision", sa.Integer, primary_key=True),
    sa.Column("hash", sa.String(80), nullable=False),
    sa.Column("content", sa.JSON, nullable=False),
    sa.Column("created_at", sa.Double, nullable=False),
    sa.Column("source", sa.String(16), nullable=False),
)

plans = sa.Table(
    "plans", metadata,
    sa.Column("id", sa.String(64), primary_key=True),
    sa.Column("created_at", sa.Double, nullable=False),
    sa.Column("status", sa.String(64), nullable=False),
    sa.Column("request", sa.JSON, nullable=True),      # NULL once expired (the tombstone keeps id and times)
    sa.Column("result", sa.JSON, nullable=True),
    sa.Column("robot_hash", sa.String(80), nullable=False),
    sa.Column("scene_name", sa.String(200), nullable=True),
    sa.Column("scene_revision", sa.Integer, nullable=True),
    sa.Column("scene_hash", sa.String(80), nullable=True),
    sa.Column("client", sa.String(200), nullable=True),
    sa.Column("expired_at", sa.Double, nullable=True),
    sa.Index("ix_plans_created", "created_at", "id"),
    sa.Index("ix_plans_status", "status", "created_at"),
    sa.Index("ix_plans_scene", "scene_name", "created_at"),    # revision 0002
)

executions = sa.Table(
    "executions", metadata,
    sa.Column("id", sa.String(64), primary_key=True),
    sa.Column("plan_id", sa.String(64), sa.ForeignKey("plans.id"), nullable=False),
    sa.Column("controller", sa.String(200), nullable=False),
    sa.Column("robot_hash", sa.String(80), nullable=False),
    sa.Column("status", sa.String(16), nullable=False),
    sa.Column("code", sa.String(64), nullable=True),
    sa.Column("detail", sa.Text, nullable=False, server_default=""),
    sa.Column("started_at", sa.Double, nullable=False),
    sa.Column("ended_at", sa.Double, nullable=True),
    sa.Column("rate_hz", sa.Double, nullable=True),
    sa.Column("summary", sa.JSON, nullable=True),
    sa.Column("owner", sa.String(300), nullable=True),           # revision 0002
    sa.Index("ix_executions_started", "started_at", "id"),
    sa.Index("ix_executions_plan", "plan_id"),
    sa.Index("ix_executions_status", "status", "started_at"),
)

execution_log = sa.Table(
    "execution_log", metadata,
    sa.Column("id", BigId, primary_key=True, autoincrement=True),
    sa.Column("execution_id", sa.String(64), sa.ForeignKey("executions.id", ondelete="CASCADE"), nullable=False),
    sa.Column("kind", sa.String(16), nullable=False),
    sa.Column("t", sa.Double, nullable=False),
    sa.Column("seq", sa.BigInteger, nullable=True),
    sa.Column("sections", sa.JSON, nullable=True),
    sa.Column("lengths", sa.JSON, nullable=True),
    sa.Column("pressures", sa.JSON, nullable=True),
    sa.Column("tracking_error", sa.Double, nullable=True),
    sa.Index("ix_execution_log_execution", "execution_id", "id"),
)

# revision 0002
controller_leases = sa.Table(
    "controller_leases", metadata,
    sa.Column("controller", sa.String(200), primary_key=True),
    sa.Column("owner", sa.String(100), nullable=False),
    sa.Column("address", sa.String(300), nullable=False),
    sa.Column("host", sa.String(255), nullable=False),
    sa.Column("pid", sa.Integer, nullable=False),
    sa.Column("acquired_at", sa.Double, nullable=False),
    sa.Column("expires_at", sa.Double, nullable=False),
)
