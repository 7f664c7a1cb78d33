"""SQLAlchemy 2 models of the registry. Portable types only (JSON, not SQLite specifics).

Arrays (cluster mean, covariance, r0; pending patterns) are stored as JSON lists.

Cluster ids are never reused: they come from the ``counters`` row "cluster" (the next id
to give), not from max(id) + 1, so that a forgotten cluster's id can never be mistaken for a
later one's (a run's stored contribution names its clusters by id). A cluster's ``uid`` is
its identity across registries: export carries it, import recognises it."""

from __future__ import annotations

import uuid
from datetime import datetime, timezone

import numpy as np
from sqlalchemy import (JSON, Boolean, DateTime, Float, ForeignKey, Integer, MetaData, String, TypeDecorator,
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


class MalformedRow(ValueError):
    """A row's stored value is not what fdi-audit writes (the file was changed by hand or by
    another program); ``Registry.translate`` names the registry."""


class Numbers(TypeDecorator):
    """A JSON list, or list of equal-length lists, of finite numbers (a mean, a covariance).
    Anything else read back raises MalformedRow instead of failing later in numpy."""

    impl = JSON
    cache_ok = True

    def process_result_value(self, value, dialect):
        if value is None:
            return None
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is None or a.ndim not in (1, 2) or not np.isfinite(a).all():
            raise MalformedRow(f"a stored array is not a list of finite numbers ({str(value)[:40]!r})")
        return value

    def result_processor(self, dialect, coltype):
        process = super().result_processor(dialect, coltype)

        def checked(value):
            try:
                return process(value)
            except MalformedRow:
                raise
            except ValueError as err:  # not JSON at all
                raise MalformedRow(f"a stored array is not JSON ({err})") from None

        return checked


def new_uid() -> str:
    return uuid.uuid4().hex


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


#: the length limits of the text columns (checked before a write: SQLite does not enforce them)
LABEL_LENGTH = 500
SYSTEM_NAME_LENGTH = 200
PATH_LENGTH = 4096


class Counter(Base):
    """A named counter that only grows, e.g. "cluster": the next cluster id to give. A table
    rather than AUTOINCREMENT or a sequence: the same on SQLite and PostgreSQL, inside the
    write transaction (read FOR UPDATE, it is also the write lock on PostgreSQL), and stage 2
    numbers its new clusters before they are inserted."""

    __tablename__ = "counters"

    name: Mapped[str] = mapped_column(String(40), primary_key=True)
    value: Mapped[int] = mapped_column(Integer)


class System(Base):
    """A system whose logs share one model structure and one sample time."""

    __tablename__ = "systems"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(SYSTEM_NAME_LENGTH), unique=True)
    na: Mapped[int] = mapped_column(Integer)
    nb: Mapped[int] = mapped_column(Integer)
    nk: Mapped[int] = mapped_column(Integer)
    sample_time: Mapped[float] = mapped_column(Float)
    config: Mapped[dict] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Run(Base):
    """One analysed log. ``contribution``: {cluster id: {count, mean, covariance}} of the
    patterns this run added, so that ``--force`` can take them out again. ``selectors``:
    the time/input/output columns it was read with (``analysis.Selectors`` as a dict; None
    for runs stored before revision 0002)."""

    __tablename__ = "runs"
    __table_args__ = (UniqueConstraint("system_id", "sha256"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    system_id: Mapped[int] = mapped_column(ForeignKey("systems.id", ondelete="CASCADE"), index=True)
    path: Mapped[str] = mapped_column(String(PATH_LENGTH))
    sha256: Mapped[str] = mapped_column(String(64), index=True)
    samples: Mapped[int] = mapped_column(Integer)
    analysed_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    config: Mapped[dict] = mapped_column(JSON)
    contribution: Mapped[dict] = mapped_column(JSON, default=dict)
    selectors: Mapped[dict | None] = mapped_column(JSON, nullable=True)

    segments: Mapped[list["SegmentRow"]] = relationship(
        back_populates="run", cascade="all, delete-orphan", order_by="SegmentRow.position")


class Cluster(Base):
    """A learned operating condition of one system (paper: a class). ``uid``: 32 hex
    digits, unique; nullable in the schema only because SQLite cannot add a NOT NULL column
    without rebuilding the table (which, with the segments' ON DELETE SET NULL, would drop
    every segment's cluster); every row has one."""

    __tablename__ = "clusters"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    uid: Mapped[str | None] = mapped_column(String(32), nullable=True, unique=True, index=True, default=new_uid)
    system_id: Mapped[int] = mapped_column(ForeignKey("systems.id", ondelete="CASCADE"), index=True)
    mean: Mapped[list] = mapped_column(Numbers)
    covariance: Mapped[list] = mapped_column(Numbers)
    r0: Mapped[list] = mapped_column(Numbers)
    count: Mapped[int] = mapped_column(Integer)
    label: Mapped[str | None] = mapped_column(String(LABEL_LENGTH), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    first_run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"), nullable=True)
    last_run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"), nullable=True)

    system: Mapped[System] = relationship()
    first_run: Mapped[Run | None] = relationship(foreign_keys=[first_run_id])
    last_run: Mapped[Run | None] = relationship(foreign_keys=[last_run_id])


class SegmentRow(Base):
    """One segment of a run, in order (``position``); sample indices [start, end); a
    two-sided transition's change point ``change_at`` and its interval [change_lo, change_hi]."""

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
    change_at: Mapped[int | None] = mapped_column(Integer, nullable=True)
    change_lo: Mapped[int | None] = mapped_column(Integer, nullable=True)
    change_hi: Mapped[int | None] = mapped_column(Integer, nullable=True)

    run: Mapped[Run] = relationship(back_populates="segments")


class PendingPatternRow(Base):
    """A guard-zone pattern not decided yet; re-decided in later runs of its system."""

    __tablename__ = "pending_patterns"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    system_id: Mapped[int] = mapped_column(ForeignKey("systems.id", ondelete="CASCADE"), index=True)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"), nullable=True)
    x: Mapped[list] = mapped_column(Numbers)
    cov: Mapped[list] = mapped_column(Numbers)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
