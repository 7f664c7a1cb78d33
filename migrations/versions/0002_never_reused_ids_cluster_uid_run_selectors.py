"""cluster ids never reused (counters), cluster uid, run selectors

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-18 14:00:00

- ``counters``: the row "cluster" is the next cluster id to give. Seeded past every id the
  registry ever gave that it still mentions: the clusters' and the ids in the runs' stored
  contributions (a forgotten cluster's id lives on there; before this revision the next
  new cluster took it again).
- ``clusters.uid``: the identity export/import recognises. Existing clusters get
  uuid5(system name, id, created_at), the same as an import of an export made before this
  revision derives (``repository.legacy_uid``), so that both recognise each other.
- ``runs.selectors``: the columns a run was read with (NULL for runs stored before).

Only ADD COLUMN and CREATE INDEX: no table is rebuilt. (SQLite rebuilds a table for most
ALTERs, and dropping the old ``clusters`` with foreign keys on would fire the segments'
ON DELETE SET NULL and lose every segment's cluster.)
"""
import uuid
from datetime import timezone
from typing import Sequence, Union

from alembic import op
import sqlalchemy as sa


revision: str = '0002'
down_revision: Union[str, None] = '0001'
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None

#: keep equal to repository.LEGACY_UID_NAMESPACE
LEGACY_UID_NAMESPACE = uuid.UUID("6f1c2a34-8d0e-4b7a-9c55-0f4a1e2d3b6c")


def legacy_uid(system: str, cluster_id: int, created_at) -> str:
    """A copy of repository.legacy_uid (a migration must not change when the code does)."""
    when = (created_at if created_at.tzinfo else created_at.replace(tzinfo=timezone.utc)).astimezone(timezone.utc)
    return uuid.uuid5(LEGACY_UID_NAMESPACE, f"{system}/{cluster_id}/{when.isoformat()}").hex


def upgrade() -> None:
    counters = op.create_table('counters',
    sa.Column('name', sa.String(length=40), nullable=False),
    sa.Column('value', sa.Integer(), nullable=False),
    sa.PrimaryKeyConstraint('name', name=op.f('pk_counters'))
    )
    op.add_column('clusters', sa.Column('uid', sa.String(length=32), nullable=True))
    op.add_column('runs', sa.Column('selectors', sa.JSON(), nullable=True))

    conn = op.get_bind()
    systems = sa.table('systems', sa.column('id', sa.Integer), sa.column('name', sa.String))
    clusters = sa.table('clusters', sa.column('id', sa.Integer), sa.column('system_id', sa.Integer),
                        sa.column('created_at', sa.DateTime(timezone=True)), sa.column('uid', sa.String))
    runs = sa.table('runs', sa.column('contribution', sa.JSON))
    names = dict(conn.execute(sa.select(systems.c.id, systems.c.name)).all())
    seen = [0]
    for cid, system_id, created_at in conn.execute(
            sa.select(clusters.c.id, clusters.c.system_id, clusters.c.created_at)).all():
        seen.append(cid)
        conn.execute(clusters.update().where(clusters.c.id == cid)
                     .values(uid=legacy_uid(names[system_id], cid, created_at)))
    for (contribution,) in conn.execute(sa.select(runs.c.contribution)).all():
        seen += [int(k) for k in (contribution or {}) if str(k).isdigit()]
    conn.execute(counters.insert().values(name='cluster', value=max(seen) + 1))

    with op.batch_alter_table('clusters', schema=None, recreate='never') as batch_op:
        batch_op.create_index(batch_op.f('ix_clusters_uid'), ['uid'], unique=True)


def downgrade() -> None:
    with op.batch_alter_table('clusters', schema=None, recreate='never') as batch_op:
        batch_op.drop_index(batch_op.f('ix_clusters_uid'))
    # DROP COLUMN needs SQLite >= 3.35; never a table rebuild (see the docstring)
    op.drop_column('runs', 'selectors')
    op.drop_column('clusters', 'uid')
    op.drop_table('counters')
