"""segments: change points of the two-sided analysis

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-24 16:00:00

- ``segments.change_at``: a transition's most likely change point (the first sample of the
  new condition), and ``change_lo`` / ``change_hi`` its confidence interval, sample indices;
  NULL for every other segment and for runs stored before (analysed causally).

Only ADD COLUMN: no table is rebuilt (see 0002).
"""
from typing import Sequence, Union

from alembic import op
import sqlalchemy as sa


revision: str = '0003'
down_revision: Union[str, None] = '0002'
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    for name in ('change_at', 'change_lo', 'change_hi'):
        op.add_column('segments', sa.Column(name, sa.Integer(), nullable=True))


def downgrade() -> None:
    # DROP COLUMN needs SQLite >= 3.35; never a table rebuild (see 0002)
    for name in ('change_hi', 'change_lo', 'change_at'):
        op.drop_column('segments', name)
