"""Initial schema: scene revisions, plans, executions, the execution log.

Revision ID: 0001
Revises:
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

BigId = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def upgrade() -> None:
    op.create_table(
        "scene_revisions",
        sa.Column("name", sa.String(200), primary_key=True),
        sa.Column("revision", sa.Integer, primary_key=True),
        sa.Column("hash", sa.String(80), nullable=False),
        sa.Column("content", sa.JSON, nullable=False),
        sa.Column("created_at", sa.Double, nullable=False),
        sa.Column("source", sa.String(16), nullable=False),
    )
    op.create_table(
        "plans",
        sa.Column("id", sa.String(64), primary_key=True),
        sa.Column("created_at", sa.Double, nullable=False),
        sa.Column("status", sa.String(64), nullable=False),
        sa.Column("request", sa.JSON, nullable=True),
        sa.Column("result", sa.JSON, nullable=True),
        sa.Column("robot_hash", sa.String(80), nullable=False),
        sa.Column("scene_name", sa.String(200), nullable=True),
        sa.Column("scene_revision", sa.Integer, nullable=True),
        sa.Column("scene_hash", sa.String(80), nullable=True),
        sa.Column("client", sa.String(200), nullable=True),
        sa.Column("expired_at", sa.Double, nullable=True),
    )
    op.create_index("ix_plans_created", "plans", ["created_at", "id"])
    op.create_index("ix_plans_status", "plans", ["status", "created_at"])
    op.create_table(
        "executions",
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
    )
    op.create_index("ix_executions_started", "executions", ["started_at", "id"])
    op.create_index("ix_executions_plan", "executions", ["plan_id"])
    op.create_index("ix_executions_status", "executions", ["status", "started_at"])
    op.create_table(
        "execution_log",
        sa.Column("id", BigId, primary_key=True, autoincrement=True),
        sa.Column("execution_id", sa.String(64), sa.ForeignKey("executions.id", ondelete="CASCADE"),
                  nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("t", sa.Double, nullable=False),
        sa.Column("seq", sa.BigInteger, nullable=True),
        sa.Column("sections", sa.JSON, nullable=True),
        sa.Column("lengths", sa.JSON, nullable=True),
        sa.Column("pressures", sa.JSON, nullable=True),
        sa.Column("tracking_error", sa.Double, nullable=True),
    )
    op.create_index("ix_execution_log_execution", "execution_log", ["execution_id", "id"])


def downgrade() -> None:
    for table in ("execution_log", "executions", "plans", "scene_revisions"):
        op.drop_table(table)
