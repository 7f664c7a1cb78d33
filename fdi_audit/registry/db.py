"""Where the registry is, how to connect, and the programmatic Alembic upgrade.

Location: ``--registry PATH-or-URL`` > env ``FDI_AUDIT_REGISTRY`` > ``./fdi-registry.sqlite``.
SQLite connections use WAL and a busy timeout, and write transactions start with
``BEGIN IMMEDIATE`` so that concurrent writers queue instead of failing with 'database is
locked' at commit. Everything SQLite-specific is behind ``if dialect == 'sqlite'``."""

from __future__ import annotations

import importlib.resources
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from sqlalchemy import Engine, create_engine, event, inspect, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError, OperationalError, SQLAlchemyError
from sqlalchemy.orm import Session

from fdi_audit.errors import RegistryError

ENV_VAR = "FDI_AUDIT_REGISTRY"
DEFAULT_FILE = "fdi-registry.sqlite"
BUSY_TIMEOUT_MS = 60_000


def resolve_location(registry: str | None = None) -> tuple[str, str]:
    """(SQLAlchemy URL, text to show the user) for ``registry`` (a path or a URL), else the
    environment variable, else ``./fdi-registry.sqlite``."""
    value = registry or os.environ.get(ENV_VAR) or DEFAULT_FILE
    if "://" in value:
        try:
            url = make_url(value)
        except ArgumentError:
            raise RegistryError(f"registry URL {value!r} is not a SQLAlchemy URL; pass a file path "
                                f"or e.g. sqlite:///registry.sqlite") from None
        if url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:"):
            return value, str(Path(url.database).resolve())
        return value, url.render_as_string(hide_password=True)
    path = Path(value).expanduser().resolve()
    if path.is_dir():
        raise RegistryError(f"registry {path} is a directory; pass a file, "
                            f"e.g. --registry {path / DEFAULT_FILE}")
    if not path.parent.is_dir():
        raise RegistryError(f"the directory of registry {path} does not exist; create it or pass "
                            f"another --registry PATH")
    return "sqlite:///" + str(path), str(path)


def make_engine(url: str) -> Engine:
    try:
        engine = create_engine(url)
    except (ArgumentError, SQLAlchemyError, ImportError) as err:
        raise RegistryError(f"cannot open registry {url!r}: {err}; pass --registry PATH or a "
                            f"valid SQLAlchemy URL") from None
    if engine.dialect.name == "sqlite":
        @event.listens_for(engine, "connect")
        def sqlite_connect(dbapi_connection, _record):
            dbapi_connection.isolation_level = None  # we emit BEGIN ourselves (below)
            cursor = dbapi_connection.cursor()
            cursor.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
            cursor.execute("PRAGMA journal_mode = WAL")
            cursor.execute("PRAGMA foreign_keys = ON")
            cursor.close()

        @event.listens_for(engine, "begin")
        def sqlite_begin(conn):
            write = conn.get_execution_options().get("fdi_write", False)
            conn.exec_driver_sql("BEGIN IMMEDIATE" if write else "BEGIN")
    return engine


def migrations_dir() -> Path:
    """The Alembic script directory: inside the installed package (the wheel maps the
    top-level migrations/ to fdi_audit/_migrations), else the source tree's migrations/."""
    try:
        packaged = importlib.resources.files("fdi_audit") / "_migrations"
        if packaged.is_dir() and (packaged / "env.py").is_file():
            return Path(str(packaged))
    except (ModuleNotFoundError, TypeError, OSError):
        pass
    source = Path(__file__).resolve().parents[2] / "migrations"
    if (source / "env.py").is_file():
        return source
    raise RegistryError("the registry migrations are missing from this installation; "
                        "reinstall fdi-audit (pip install --force-reinstall fdi-audit)")


#: the newest migration in migrations/versions (tests/test_registry_migrations.py checks it
#: against alembic's head): a registry stamped with it needs no alembic at all
HEAD_REVISION = "0001"


def alembic_config(connection=None, stdout=None):
    """An Alembic Config for the registry's script directory; ``connection`` is handed to
    env.py; alembic's messages go to ``stdout`` (default: discarded)."""
    import io

    from alembic.config import Config

    cfg = Config(stdout=stdout if stdout is not None else io.StringIO())
    cfg.set_main_option("script_location", str(migrations_dir()).replace("%", "%%"))
    if connection is not None:
        cfg.attributes["connection"] = connection
    return cfg


def head_revision() -> str | None:
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(alembic_config()).get_current_head()


class Registry:
    """A connection to one registry. ``session()`` reads; ``write()`` is one short write
    transaction (``BEGIN IMMEDIATE`` on SQLite), committed on success, rolled back on error."""

    def __init__(self, registry: str | None = None, upgrade: bool = True):
        self.url, self.display = resolve_location(registry)
        self.engine = make_engine(self.url)
        if upgrade:
            self.ensure_current()

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> "Registry":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- migrations -------------------------------------------------------------------
    def current_revision(self) -> str | None:
        from alembic.runtime.migration import MigrationContext

        with self.translate():
            with self.engine.connect() as conn:
                return MigrationContext.configure(conn).get_current_revision()

    def upgrade(self, revision: str = "head") -> None:
        """Run the migrations up to ``revision`` in one write transaction."""
        from alembic import command
        from alembic.util import CommandError

        with self.translate():
            with self.engine.execution_options(fdi_write=True).begin() as conn:
                try:
                    command.upgrade(alembic_config(conn), revision)
                except CommandError as err:
                    raise RegistryError(f"cannot migrate registry {self.display}: {err}; "
                                        f"a newer fdi-audit may have written it, upgrade fdi-audit") from None

    def stamped_revision(self) -> str | None:
        """The revision stamped in the registry (alembic's version table), read without
        importing alembic (~0.5 s, tens of MB); None for an empty registry."""
        with self.translate(), self.engine.connect() as conn:
            if not inspect(conn).has_table("alembic_version"):
                return None
            return conn.execute(text("SELECT version_num FROM alembic_version")).scalar()

    def ensure_current(self) -> None:
        """Create or upgrade the registry if it is not at the newest revision."""
        if self.stamped_revision() == HEAD_REVISION:
            return
        from alembic.script import ScriptDirectory

        script = ScriptDirectory.from_config(alembic_config())
        current = self.current_revision()
        if current == script.get_current_head():
            return
        if current is not None:
            try:
                script.get_revision(current)
            except Exception:
                raise RegistryError(f"registry {self.display} is at revision {current}, which this "
                                    f"fdi-audit does not know; upgrade fdi-audit") from None
        self.upgrade()

    # --- sessions ---------------------------------------------------------------------
    @contextmanager
    def translate(self) -> Iterator[None]:
        try:
            yield
        except OperationalError as err:
            raise RegistryError(f"registry {self.display} cannot be used: {err.orig}; check the path "
                                f"and permissions, or pass another --registry") from None

    @contextmanager
    def session(self) -> Iterator[Session]:
        with self.translate(), Session(self.engine, expire_on_commit=False) as session:
            yield session

    @contextmanager
    def write(self) -> Iterator[Session]:
        with self.translate(), Session(self.engine.execution_options(fdi_write=True),
                                       expire_on_commit=False) as session:
            with session.begin():
                yield session
