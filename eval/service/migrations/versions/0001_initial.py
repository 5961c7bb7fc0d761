"""The jobs queue and the stored results.

Revision ID: 0001
Revises:
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "jobs",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("kind", sa.String(32), nullable=False),
        sa.Column("spec", sa.JSON, nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("attempts", sa.Integer, nullable=False),
        sa.Column("max_attempts", sa.Integer, nullable=False),
        sa.Column("created_s", sa.Float, nullable=False),
        sa.Column("started_s", sa.Float),
        sa.Column("finished_s", sa.Float),
        sa.Column("heartbeat_s", sa.Float),
        sa.Column("worker", sa.String(128)),
        sa.Column("claim_token", sa.String(64)),
        sa.Column("error", sa.Text),
        sa.Column("result", sa.JSON),
    )
    op.create_index("ix_jobs_status", "jobs", ["status"])
    op.create_table(
        "results",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("job_id", sa.Integer, sa.ForeignKey("jobs.id"), nullable=False),
        sa.Column("policy", sa.String(512), nullable=False),
        sa.Column("method", sa.String(256), nullable=False),
        sa.Column("suite", sa.String(64)),
        sa.Column("category", sa.String(128), nullable=False),
        sa.Column("episodes", sa.Integer, nullable=False),
        sa.Column("success_rate", sa.Float),
        sa.Column("metrics", sa.JSON, nullable=False),
        sa.Column("out", sa.Text),
        sa.Column("created_s", sa.Float, nullable=False),
        sa.UniqueConstraint("job_id", "category", name="uq_results_job_category"),
    )
    op.create_index("ix_results_job_id", "results", ["job_id"])
    op.create_index("ix_results_policy", "results", ["policy"])
    op.create_index("ix_results_suite", "results", ["suite"])


def downgrade() -> None:
    op.drop_table("results")
    op.drop_table("jobs")
