"""Where the registry is, how to connect, and the programmatic Alembic upgrade.

Location: ``--registry PATH-or-URL`` > env ``FDI_AUDIT_REGISTRY`` > ``./fdi-registry.sqlite``.

A ``Registry`` opens for writing (the default: creates or migrates the schema, but only in
an empty database or one of ours) or ``read_only`` (never writes a byte: a missing file is
an empty registry and is not created; SQLite opens with ``mode=ro``, falling back to
``immutable=1`` when a WAL file's shared-memory file cannot be created). A registry file in
WAL mode and write transactions starting with ``BEGIN IMMEDIATE`` let concurrent writers
queue instead of failing with 'database is locked' at commit. Everything SQLite-specific is
behind ``if dialect == 'sqlite'``."""

from __future__ import annotations

import importlib.resources
import os
import sqlite3
import stat
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator
from urllib.parse import quote, unquote, urlsplit

from sqlalchemy import Engine, create_engine, event, inspect, select, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError, DatabaseError, IntegrityError, OperationalError, SQLAlchemyError
from sqlalchemy.orm import Session

from fdi_audit.errors import RegistryError
from fdi_audit.registry.models import MalformedRow

ENV_VAR = "FDI_AUDIT_REGISTRY"
DEFAULT_FILE = "fdi-registry.sqlite"
BUSY_TIMEOUT_MS = 60_000
#: the tables every revision of our schema has (a database with other tables is not ours)
OUR_TABLES = frozenset({"systems", "runs", "clusters", "segments", "pending_patterns"})


def shown(value: str) -> str:
    """``value`` printable whatever it holds (undecodable command-line bytes arrive as
    surrogate escapes, which cannot be written to a terminal)."""
    return value.encode("utf-8", "backslashreplace").decode("utf-8")


def resolve_path(value: str) -> Path:
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise RegistryError(f"registry path {shown(value)} is not valid UTF-8; rename the file or pass "
                            f"another --registry PATH") from None
    try:
        path = Path(value).expanduser().resolve()
        mode = path.stat().st_mode if path.exists() else None
    except (RuntimeError, OSError) as err:  # RuntimeError: a symlink loop (Python < 3.13)
        raise RegistryError(f"registry path {shown(value)} cannot be resolved ({err}); fix the symbolic "
                            f"link or pass another --registry PATH") from None
    if mode is not None and not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):  # a directory: said below
        raise RegistryError(f"registry {path} is not a regular file (a FIFO, socket or device); "
                            f"pass a registry file, e.g. --registry {DEFAULT_FILE}")
    if not path.parent.is_dir():
        raise RegistryError(f"the directory of registry {path} does not exist; create it or pass "
                            f"another --registry PATH")
    return path


def sqlite_file(url: str) -> Path | None:
    """The file of a SQLite URL (plain or a ``file:`` URI filename), None for an in-memory
    database or another back end."""
    parsed = make_url(url)
    database = parsed.database
    if parsed.get_backend_name() != "sqlite" or database in (None, "", ":memory:"):
        return None
    if database.startswith("file:"):
        uri = urlsplit(database)
        if uri.path in ("", ":memory:") or parsed.query.get("mode") == "memory":
            return None
        return resolve_path(unquote(uri.path))
    return resolve_path(database)


def resolve_location(registry: str | None = None) -> tuple[str, str]:
    """(SQLAlchemy URL, text to show the user) for ``registry`` (a path or a URL), else the
    environment variable, else ``./fdi-registry.sqlite``."""
    value = registry or os.environ.get(ENV_VAR) or DEFAULT_FILE
    if "://" in value:
        try:
            url = make_url(value)
            path = sqlite_file(value)
        except (ArgumentError, ValueError):  # ValueError: e.g. a port that is not a number
            raise RegistryError(f"registry URL {shown(value)!r} is not a SQLAlchemy URL; pass a file path "
                                f"or e.g. sqlite:///registry.sqlite") from None
        return value, str(path) if path is not None else url.render_as_string(hide_password=True)
    path = resolve_path(value)
    if path.is_dir():
        raise RegistryError(f"registry {path} is a directory; pass a file, "
                            f"e.g. --registry {path / DEFAULT_FILE}")
    return "sqlite:///" + str(path), str(path)


def open_read_only(path: Path) -> sqlite3.Connection:
    """A connection that cannot write ``path``: ``mode=ro``; if reading needs a WAL
    shared-memory file that cannot be created (a read-only directory) and there is no
    WAL content to replay, ``immutable=1``."""
    uri = "file:" + quote(str(path)) + "?mode=ro"
    con = sqlite3.connect(uri, uri=True, check_same_thread=False)
    try:
        con.execute("SELECT count(*) FROM sqlite_master").fetchone()
        return con
    except sqlite3.OperationalError:
        con.close()
        wal = Path(str(path) + "-wal")
        if wal.exists() and wal.stat().st_size > 0:
            raise
    return sqlite3.connect(uri + "&immutable=1", uri=True, check_same_thread=False)


def make_engine(url: str, read_only_file: Path | None = None) -> Engine:
    """An engine for ``url``; with ``read_only_file``, one whose connections cannot write it."""
    try:
        engine = create_engine(url, **({"creator": lambda: open_read_only(read_only_file)}
                                       if read_only_file is not None else {}))
    except (ArgumentError, SQLAlchemyError, ImportError) as err:
        raise RegistryError(f"cannot open registry {make_url(url).render_as_string(hide_password=True)!r}: "
                            f"{err}; pass --registry PATH or a valid SQLAlchemy URL") from None
    if engine.dialect.name == "sqlite":
        @event.listens_for(engine, "connect")
        def sqlite_connect(dbapi_connection, _record):
            dbapi_connection.isolation_level = None  # we emit BEGIN ourselves (below)
            cursor = dbapi_connection.cursor()
            cursor.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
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
HEAD_REVISION = "0002"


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


def known_revision(revision: str) -> bool:
    from alembic.script import ScriptDirectory

    try:
        return ScriptDirectory.from_config(alembic_config()).get_revision(revision) is not None
    except Exception:  # alembic raises several kinds for an unknown or malformed id
        return False


class Registry:
    """A connection to one registry. ``session()`` reads; ``write()`` is one short write
    transaction (``BEGIN IMMEDIATE`` on SQLite), committed on success, rolled back on error.

    Writable (default): with ``upgrade`` the schema is created (empty database; a missing
    file only if ``create``) or migrated (ours) now. ``read_only``: nothing is ever written;
    ``empty`` tells a missing file or a database with no tables; ``session()`` refuses a
    schema older than this fdi-audit's (``fdi-audit db upgrade`` migrates it)."""

    def __init__(self, registry: str | None = None, upgrade: bool = True, read_only: bool = False,
                 create: bool = True):
        self.url, self.display = resolve_location(registry)
        self.read_only = read_only
        self.file = sqlite_file(self.url)
        self.memory = self.file is None and make_url(self.url).get_backend_name() == "sqlite"
        missing = self.file is not None and not self.file.exists()
        if missing and not create and not read_only:
            raise self.no_registry_yet()
        self.engine = make_engine(self.url, self.file if read_only and not missing else None)
        self.empty, self.revision = (True, None) if read_only and (missing or self.memory) else self.examine()
        if self.empty and not create and not read_only and not self.memory:  # an empty file: no registry either
            self.close()
            raise self.no_registry_yet()
        if upgrade and not read_only:
            self.ensure_current()

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> "Registry":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def no_registry_yet(self) -> RegistryError:
        return RegistryError(f"there is no registry at {self.display} yet; analyze a log first "
                             f"(fdi-audit analyze LOG --registry {self.display}), or pass the --registry "
                             f"that holds yours (`fdi-audit runs --registry PATH` lists its runs)")

    # --- what the database holds ----------------------------------------------------------
    def examine(self) -> tuple[bool, str | None]:
        """(empty, stamped revision) of the database; refuses one of another application."""
        with self.translate(), self.engine.connect() as conn:
            tables = set(inspect(conn).get_table_names())
            revision = (conn.execute(text("SELECT version_num FROM alembic_version")).scalar()
                        if "alembic_version" in tables else None)
        if not tables - {"alembic_version"} and revision is None:
            return True, None
        if "alembic_version" not in tables or not OUR_TABLES <= tables:
            others = ", ".join(sorted(tables - OUR_TABLES - {"alembic_version"})[:5]) or ", ".join(sorted(tables))
            raise RegistryError(f"{self.display} is not an fdi-audit registry (it holds other tables: {others}); "
                                f"fdi-audit never writes into another application's database: pass another "
                                f"--registry PATH")
        return False, revision

    # --- migrations -------------------------------------------------------------------
    def current_revision(self) -> str | None:
        if self.read_only:
            return self.revision
        from alembic.runtime.migration import MigrationContext

        with self.translate():
            with self.engine.connect() as conn:
                return MigrationContext.configure(conn).get_current_revision()

    def upgrade(self, revision: str = "head") -> None:
        """Run the migrations up to ``revision`` in one write transaction (an empty
        database or one of ours only)."""
        from alembic import command
        from alembic.util import CommandError

        if self.read_only:
            raise RuntimeError("Registry(read_only=True).upgrade()")
        self.empty, self.revision = self.examine()
        self.use_wal()
        with self.translate():
            with self.engine.execution_options(fdi_write=True).begin() as conn:
                try:
                    command.upgrade(alembic_config(conn), revision)
                except CommandError as err:
                    raise RegistryError(f"cannot migrate registry {self.display}: {err}; "
                                        f"a newer fdi-audit may have written it, upgrade fdi-audit") from None
        self.empty, self.revision = False, self.stamped_revision()

    def use_wal(self) -> None:
        """Switch a SQLite registry to WAL once (the mode stays with the file)."""
        if self.engine.dialect.name != "sqlite" or self.memory:
            return
        with self.translate():
            raw = self.engine.raw_connection()  # outside a transaction (no BEGIN from the event)
            try:
                if raw.driver_connection.execute("PRAGMA journal_mode").fetchone()[0] != "wal":
                    raw.driver_connection.execute("PRAGMA journal_mode = WAL")
            finally:
                raw.close()

    def stamped_revision(self) -> str | None:
        """The revision stamped in the registry (alembic's version table), read without
        importing alembic (~0.5 s, tens of MB); None for an empty registry."""
        if self.read_only:
            return self.revision
        with self.translate(), self.engine.connect() as conn:
            if not inspect(conn).has_table("alembic_version"):
                return None
            return conn.execute(text("SELECT version_num FROM alembic_version")).scalar()

    def check_known(self, revision: str | None) -> None:
        if revision is not None and revision != HEAD_REVISION and not known_revision(revision):
            raise RegistryError(f"registry {self.display} is at revision {revision}, which this "
                                f"fdi-audit does not know; upgrade fdi-audit")

    def ensure_current(self) -> None:
        """Create or upgrade the registry if it is not at the newest revision."""
        if self.revision == HEAD_REVISION:
            return
        self.check_known(self.revision)
        self.upgrade()

    def require_current(self) -> None:
        """For reading: refuse an empty registry or an older schema (without migrating it)."""
        if self.empty:
            raise self.no_registry_yet()
        if self.revision != HEAD_REVISION:
            self.check_known(self.revision)
            raise RegistryError(f"registry {self.display} has an older schema (revision {self.revision}); "
                                f"migrate it with `fdi-audit db upgrade --registry {self.display}` "
                                f"(analyze migrates it too)")

    # --- sessions ---------------------------------------------------------------------
    def damaged(self, err: Exception) -> RegistryError:
        reason = getattr(err, "orig", None) or err
        if self.engine.dialect.name != "sqlite":
            return RegistryError(f"registry {self.display} cannot be used: {reason}; check the URL, "
                                 f"the server and your rights, or pass another --registry")
        return RegistryError(f"registry {self.display} is damaged or not an SQLite database ({reason}); "
                             f"pass another --registry, or restore the file from a backup (`sqlite3 FILE "
                             f".recover` may save what is left)")

    @contextmanager
    def translate(self) -> Iterator[None]:
        try:
            yield
        except IntegrityError:
            raise
        except (OperationalError, sqlite3.OperationalError) as err:
            reason = getattr(err, "orig", None) or err
            if "malformed" in str(reason) or "not a database" in str(reason):
                raise self.damaged(err) from None
            raise RegistryError(f"registry {self.display} cannot be used: {reason}; check the path "
                                f"and permissions, or pass another --registry") from None
        except (DatabaseError, sqlite3.DatabaseError) as err:
            raise self.damaged(err) from None
        except MalformedRow as err:
            raise RegistryError(f"registry {self.display} holds a value fdi-audit did not write: {err}; "
                                f"restore a backup, or pass another --registry") from None

    @contextmanager
    def session(self) -> Iterator[Session]:
        if self.read_only:
            self.require_current()
        with self.translate(), Session(self.engine, expire_on_commit=False) as session:
            yield session

    @contextmanager
    def write(self) -> Iterator[Session]:
        from fdi_audit.registry.models import Counter

        if self.read_only:
            raise RuntimeError("Registry(read_only=True).write()")
        with self.translate(), Session(self.engine.execution_options(fdi_write=True),
                                       expire_on_commit=False) as session:
            with session.begin():
                # the write lock on back ends without BEGIN IMMEDIATE (SQLite renders no FOR UPDATE)
                session.execute(select(Counter).where(Counter.name == "cluster").with_for_update())
                yield session
