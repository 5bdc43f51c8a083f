"""Controller leases (one owner per controller across processes), the execution's owner,
plans listed by scene.

Revision ID: 0002
Revises: 0001
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "controller_leases",
        sa.Column("controller", sa.String(200), primary_key=True),
        sa.Column("owner", sa.String(100), nullable=False),
        sa.Column("address", sa.String(300), nullable=False),
        sa.Column("host", sa.String(255), nullable=False),
        sa.Column("pid", sa.Integer, nullable=False),
        sa.Column("acquired_at", sa.Double, nullable=False),
        sa.Column("expires_at", sa.Double, nullable=False),
    )
    with op.batch_alter_table("executions") as batch:
        batch.add_column(sa.Column("owner", sa.String(300), nullable=True))
    op.create_index("ix_plans_scene", "plans", ["scene_name", "created_at"])


def downgrade() -> None:
    op.drop_index("ix_plans_scene", table_name="plans")
    with op.batch_alter_table("executions") as batch:
        batch.drop_column("owner")
    op.drop_table("controller_leases")
