"""SQLAlchemy 2 models of the registry. Portable types only (JSON, not SQLite specifics).

Arrays (cluster mean, covariance, r0; pending patterns) are stored as JSON lists."""

from __future__ import annotations

from datetime import datetime, timezone

from sqlalchemy import (JSON, Boolean, DateTime, Float, ForeignKey, Integer, MetaData, String,
                        UniqueConstraint)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class System(Base):
    """A system whose logs share one model structure and one sample time."""

    __tablename__ = "systems"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    na: Mapped[int] = mapped_column(Integer)
    nb: Mapped[int] = mapped_column(Integer)
    nk: Mapped[int] = mapped_column(Integer)
    sample_time: Mapped[float] = mapped_column(Float)
    config: Mapped[dict] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Run(Base):
    """One analysed log. ``contribution``: {cluster id: {count, mean, covariance}} of the
    patterns this run added, so that ``--force`` can take them out again."""

    __tablename__ = "runs"
    __table_args__ = (UniqueConstraint("system_id", "sha256"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    system_id: Mapped[int] = mapped_column(ForeignKey("systems.id", ondelete="CASCADE"), index=True)
    path: Mapped[str] = mapped_column(String(4096))
    sha256: Mapped[str] = mapped_column(String(64), index=True)
    samples: Mapped[int] = mapped_column(Integer)
    analysed_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    config: Mapped[dict] = mapped_column(JSON)
    contribution: Mapped[dict] = mapped_column(JSON, default=dict)

    segments: Mapped[list["SegmentRow"]] = relationship(
        back_populates="run", cascade="all, delete-orphan", order_by="SegmentRow.position")


class Cluster(Base):
    """A learned operating condition of one system (paper: a class)."""

    __tablename__ = "clusters"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    system_id: Mapped[int] = mapped_column(ForeignKey("systems.id", ondelete="CASCADE"), index=True)
    mean: Mapped[list] = mapped_column(JSON)
    covariance: Mapped[list] = mapped_column(JSON)
    r0: Mapped[list] = mapped_column(JSON)
    count: Mapped[int] = mapped_column(Integer)
    label: Mapped[str | None] = mapped_column(String(500), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    first_run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"), nullable=True)
    last_run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"), nullable=True)

    system: Mapped[System] = relationship()
    first_run: Mapped[Run | None] = relationship(foreign_keys=[first_run_id])
    last_run: Mapped[Run | None] = relationship(foreign_keys=[last_run_id])


class SegmentRow(Base):
    """One segment of a run, in order (``position``); sample indices [start, end)."""

    __tablename__ = "segments"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    position: Mapped[int] = mapped_column(Integer)
    kind: Mapped[str] = mapped_column(String(20))
    start: Mapped[int] = mapped_column(Integer)
    end: Mapped[int] = mapped_column(Integer)
    cluster_id: Mapped[int | None] = mapped_column(ForeignKey("clusters.id", ondelete="SET NULL"),
                                                   nullable=True, index=True)
    new_cluster: Mapped[bool] = mapped_column(Boolean, default=False)
    distance: Mapped[float | None] = mapped_column(Float, nullable=True)
    detected_at: Mapped[int | None] = mapped_column(Integer, nullable=True)
    test: Mapped[str | None] = mapped_column(String(40), nullable=True)
    patterns: Mapped[int] = mapped_column(Integer, default=0)

    run: Mapped[Run] = relationship(back_populates="segments")


class PendingPatternRow(Base):
    """A guard-zone pattern not decided yet; re-decided in later runs of its system."""

    __tablename__ = "pending_patterns"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    system_id: Mapped[int] = mapped_column(ForeignKey("systems.id", ondelete="CASCADE"), index=True)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"), nullable=True)
    x: Mapped[list] = mapped_column(JSON)
    cov: Mapped[list] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
