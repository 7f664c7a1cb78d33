"""initial registry schema

Revision ID: 0001
Revises: 
Create Date: 2026-12-12 22:38:24.790388

"""
from typing import Sequence, Union

from alembic import op
import sqlalchemy as sa


# revision identifiers, used by Alembic.
revision: str = '0001'
down_revision: Union[str, None] = None
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    op.create_table('systems',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('name', sa.String(length=200), nullable=False),
    sa.Column('na', sa.Integer(), nullable=False),
    sa.Column('nb', sa.Integer(), nullable=False),
    sa.Column('nk', sa.Integer(), nullable=False),
    sa.Column('sample_time', sa.Float(), nullable=False),
    sa.Column('config', sa.JSON(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_systems')),
    sa.UniqueConstraint('name', name=op.f('uq_systems_name'))
    )
    op.create_table('runs',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('system_id', sa.Integer(), nullable=False),
    sa.Column('path', sa.String(length=4096), nullable=False),
    sa.Column('sha256', sa.String(length=64), nullable=False),
    sa.Column('samples', sa.Integer(), nullable=False),
    sa.Column('analysed_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('config', sa.JSON(), nullable=False),
    sa.Column('contribution', sa.JSON(), nullable=False),
    sa.ForeignKeyConstraint(['system_id'], ['systems.id'], name=op.f('fk_runs_system_id_systems'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_runs')),
    sa.UniqueConstraint('system_id', 'sha256', name=op.f('uq_runs_system_id_sha256'))
    )
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_runs_sha256'), ['sha256'], unique=False)
        batch_op.create_index(batch_op.f('ix_runs_system_id'), ['system_id'], unique=False)

    op.create_table('clusters',
    sa.Column('id', sa.Integer(), autoincrement=False, nullable=False),
    sa.Column('system_id', sa.Integer(), nullable=False),
    sa.Column('mean', sa.JSON(), nullable=False),
    sa.Column('covariance', sa.JSON(), nullable=False),
    sa.Column('r0', sa.JSON(), nullable=False),
    sa.Column('count', sa.Integer(), nullable=False),
    sa.Column('label', sa.String(length=500), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('updated_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('first_run_id', sa.Integer(), nullable=True),
    sa.Column('last_run_id', sa.Integer(), nullable=True),
    sa.ForeignKeyConstraint(['first_run_id'], ['runs.id'], name=op.f('fk_clusters_first_run_id_runs'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['last_run_id'], ['runs.id'], name=op.f('fk_clusters_last_run_id_runs'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['system_id'], ['systems.id'], name=op.f('fk_clusters_system_id_systems'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_clusters'))
    )
    with op.batch_alter_table('clusters', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_clusters_system_id'), ['system_id'], unique=False)

    op.create_table('pending_patterns',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('system_id', sa.Integer(), nullable=False),
    sa.Column('run_id', sa.Integer(), nullable=True),
    sa.Column('x', sa.JSON(), nullable=False),
    sa.Column('cov', sa.JSON(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['run_id'], ['runs.id'], name=op.f('fk_pending_patterns_run_id_runs'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['system_id'], ['systems.id'], name=op.f('fk_pending_patterns_system_id_systems'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_pending_patterns'))
    )
    with op.batch_alter_table('pending_patterns', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_pending_patterns_system_id'), ['system_id'], unique=False)

    op.create_table('segments',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('run_id', sa.Integer(), nullable=False),
    sa.Column('position', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=20), nullable=False),
    sa.Column('start', sa.Integer(), nullable=False),
    sa.Column('end', sa.Integer(), nullable=False),
    sa.Column('cluster_id', sa.Integer(), nullable=True),
    sa.Column('new_cluster', sa.Boolean(), nullable=False),
    sa.Column('distance', sa.Float(), nullable=True),
    sa.Column('detected_at', sa.Integer(), nullable=True),
    sa.Column('test', sa.String(length=40), nullable=True),
    sa.Column('patterns', sa.Integer(), nullable=False),
    sa.ForeignKeyConstraint(['cluster_id'], ['clusters.id'], name=op.f('fk_segments_cluster_id_clusters'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['run_id'], ['runs.id'], name=op.f('fk_segments_run_id_runs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_segments'))
    )
    with op.batch_alter_table('segments', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_segments_cluster_id'), ['cluster_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_segments_run_id'), ['run_id'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('segments', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_segments_run_id'))
        batch_op.drop_index(batch_op.f('ix_segments_cluster_id'))

    op.drop_table('segments')
    with op.batch_alter_table('pending_patterns', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_pending_patterns_system_id'))

    op.drop_table('pending_patterns')
    with op.batch_alter_table('clusters', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_clusters_system_id'))

    op.drop_table('clusters')
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_runs_system_id'))
        batch_op.drop_index(batch_op.f('ix_runs_sha256'))

    op.drop_table('runs')
    op.drop_table('systems')
