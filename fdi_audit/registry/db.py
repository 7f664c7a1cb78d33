"""Where the registry is, how to connect, and the programmatic Alembic upgrade.

Location: ``--registry PATH-or-URL`` > env ``FDI_AUDIT_REGISTRY`` > ``./fdi-registry.sqlite``.

A ``Registry`` opens for writing (the default: creates or migrates the schema, but only in
an empty database or one of ours) or ``read_only`` (never writes a byte: a missing file is
an empty registry and is not created; SQLite opens with ``mode=ro``, falling back to
``immutable=1`` when a WAL file's shared-memory file cannot be created). A registry file in
WAL mode and write transactions starting with ``BEGIN IMMEDIATE`` let concurrent writers
queue instead of failing with 'database is locked' at commit. Everything SQLite-specific is
behind ``if dialect == 'sqlite'``.

PostgreSQL (``postgresql+psycopg://USER[:PASSWORD]@HOST[:PORT]/DB``, psycopg 3; a plain
``postgresql://`` means the same): writes run at READ COMMITTED and serialise on the
``counters`` row "cluster", locked FOR UPDATE as a write transaction's first statement
(``Registry.write``); migrations serialise on a transaction-level advisory lock (the
counters table may not exist yet). Reads run in one REPEATABLE READ snapshot (READ ONLY for a
``read_only`` registry), so that an export or a listing never mixes two commits. Server and
login problems become one line naming the fix (``postgres_problem``); the password is never
shown."""

from __future__ import annotations

import importlib.resources
import importlib.util
import os
import sqlite3
import stat
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator
from urllib.parse import quote, unquote, urlsplit

from sqlalchemy import Engine, create_engine, event, inspect, select, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import (ArgumentError, DatabaseError, DBAPIError, IntegrityError, OperationalError,
                            SQLAlchemyError)
from sqlalchemy.orm import Session

from fdi_audit.errors import RegistryError
from fdi_audit.registry.models import MalformedRow

ENV_VAR = "FDI_AUDIT_REGISTRY"
DEFAULT_FILE = "fdi-registry.sqlite"
BUSY_TIMEOUT_MS = 60_000
#: seconds to wait for a PostgreSQL server to answer a connection (libpq waits for ever)
CONNECT_TIMEOUT_S = 10
#: pg_advisory_xact_lock key of registry migrations ("fdi-audi" in ASCII), per database
MIGRATION_LOCK = 0x6664692D61756469
#: alembic keeps its migration context in module globals: one upgrade at a time per process
MIGRATING = threading.Lock()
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


POSTGRES_DRIVER = "postgresql+psycopg"
INSTALL_POSTGRES = "pip install 'fdi-audit[postgres]'"


def engine_url(url: str):
    """The SQLAlchemy URL to connect to: SQLite, or PostgreSQL through psycopg 3 (a plain
    ``postgresql://`` is taken as ``postgresql+psycopg://``, whatever SQLAlchemy's default
    driver); any other back end or driver is refused (fdi-audit is tested on these two)."""
    parsed = make_url(url)
    shown_url = parsed.render_as_string(hide_password=True)
    backend = parsed.get_backend_name()
    if backend == "sqlite":
        return parsed
    if backend != "postgresql":
        raise RegistryError(f"registry {shown_url!r}: fdi-audit keeps its registry in SQLite or PostgreSQL, not "
                            f"{backend}; pass a file path or a URL like {POSTGRES_DRIVER}://USER@HOST/DB")
    if parsed.drivername == "postgresql":
        parsed = parsed.set(drivername=POSTGRES_DRIVER)
    if parsed.drivername != POSTGRES_DRIVER:
        raise RegistryError(f"registry {shown_url!r}: fdi-audit talks to PostgreSQL through psycopg 3 only; "
                            f"write the URL as {POSTGRES_DRIVER}://... ({INSTALL_POSTGRES})")
    if importlib.util.find_spec("psycopg") is None:
        raise RegistryError(f"registry {shown_url!r} needs the PostgreSQL driver psycopg 3, which is not "
                            f"installed; install it with {INSTALL_POSTGRES} (or pip install 'psycopg[binary]')")
    return parsed


def make_engine(url: str, read_only_file: Path | None = None) -> Engine:
    """An engine for ``url``; with ``read_only_file``, one whose connections cannot write it."""
    parsed = engine_url(url)
    options: dict = {}
    if read_only_file is not None:
        options["creator"] = lambda: open_read_only(read_only_file)
    if parsed.get_backend_name() == "postgresql":
        options["connect_args"] = {k: v for k, v in (("connect_timeout", CONNECT_TIMEOUT_S),
                                                     ("application_name", "fdi-audit"))
                                   if k not in parsed.query}
    try:
        engine = create_engine(parsed, **options)
    except (ArgumentError, SQLAlchemyError, ImportError) as err:
        raise RegistryError(f"cannot open registry {parsed.render_as_string(hide_password=True)!r}: "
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


def one_line(text: str) -> str:
    return " ".join(str(text).split())


def postgres_problem(display: str, url, reason: Exception) -> RegistryError:
    """One line for an error of a PostgreSQL server or of psycopg (``reason``): what went
    wrong and how to fix it, with the URL's password (if any) starred out."""
    message = one_line(reason)
    if url.password:
        for secret in {str(url.password), quote(str(url.password), safe="")}:
            message = message.replace(secret, "***")
    state = getattr(reason, "sqlstate", None) or ""
    low = message.lower()
    where = f"{url.host or url.query.get('host') or 'the local socket'}{f':{url.port}' if url.port else ''}"
    if state == "3D000" or ('database "' in low and "does not exist" in low):
        fix = (f"the database does not exist on the server; create it (createdb {url.database}, or CREATE "
               f"DATABASE as a user who may) or fix the database name in the URL")
    elif state in ("28P01", "28000") or any(k in low for k in ("password authentication failed", "no password supplied",
                                                               "authentication failed", "role \"")):
        fix = (f"the server refused the login of user {url.username!r}; check the user and password (in the URL, "
               f"PGPASSWORD or ~/.pgpass) and the server's pg_hba.conf")
    elif state == "42501" or "permission denied" in low:
        fix = (f"user {url.username!r} lacks a right it needs here; use a database it owns (createdb -O "
               f"{url.username} DB) or GRANT it CREATE and USAGE on the schema")
    elif state in ("53300", "57P03") or "too many clients" in low:
        fix = "the server takes no more connections now; retry later, or raise its max_connections"
    elif state.startswith("57P") or any(k in low for k in ("terminating connection", "server closed the connection",
                                                           "connection is lost", "consuming input failed")):
        fix = (f"the server at {where} ended the connection (a restart, or an administrator); run the command "
               f"again (a write is committed whole or not at all)")
    elif state.startswith("08") or any(k in low for k in (
            "connection refused", "could not connect", "no such file or directory", "resolve host",
            "translate host name", "timeout expired", "network is unreachable", "connection failed",
            "is the server running")):
        fix = f"cannot reach the PostgreSQL server at {where}; start it, or fix the host and port in the URL"
    elif state == "22003" or "out of range" in low:
        fix = "a number does not fit the registry's 32-bit integer columns; nothing was written"
    else:
        fix = "check the URL, the server and your rights, or pass another --registry"
    return RegistryError(f"registry {display} cannot be used: {message}; {fix}")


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
HEAD_REVISION = "0003"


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

    @property
    def postgres(self) -> bool:
        return self.engine.dialect.name == "postgresql"

    def isolation(self, level: str) -> dict:
        """Execution options for a transaction at ``level`` on PostgreSQL (whatever the
        server's default_transaction_isolation); none on SQLite (its locks decide)."""
        return {"isolation_level": level} if self.postgres else {}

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
        with MIGRATING, self.translate():
            with self.engine.execution_options(fdi_write=True, **self.isolation("READ COMMITTED")).begin() as conn:
                if self.postgres:  # concurrent first uses: one migrates, the others then find it current
                    conn.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": MIGRATION_LOCK})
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
            return postgres_problem(self.display, make_url(self.url), reason)
        return RegistryError(f"registry {self.display} is damaged or not an SQLite database ({reason}); "
                             f"pass another --registry, or restore the file from a backup (`sqlite3 FILE "
                             f".recover` may save what is left)")

    @contextmanager
    def translate(self) -> Iterator[None]:
        try:
            yield
        except IntegrityError:
            raise
        except DBAPIError as err:
            if self.postgres:  # every error of the server or the driver: one line naming the fix
                raise self.damaged(err) from None
            if not isinstance(err, DatabaseError):
                raise
            self.sqlite_problem(err)
        except sqlite3.DatabaseError as err:
            self.sqlite_problem(err)
        except MalformedRow as err:
            raise RegistryError(f"registry {self.display} holds a value fdi-audit did not write: {err}; "
                                f"restore a backup, or pass another --registry") from None

    def sqlite_problem(self, err: Exception):
        reason = getattr(err, "orig", None) or err
        if isinstance(err, (OperationalError, sqlite3.OperationalError)) and not (
                "malformed" in str(reason) or "not a database" in str(reason)):
            raise RegistryError(f"registry {self.display} cannot be used: {reason}; check the path "
                                f"and permissions, or pass another --registry") from None
        raise self.damaged(err) from None

    @contextmanager
    def session(self) -> Iterator[Session]:
        if self.read_only:
            self.require_current()
        # one snapshot for all a read's statements (PostgreSQL's READ COMMITTED takes one each)
        engine = self.engine.execution_options(**self.isolation("REPEATABLE READ"),
                                               **({"postgresql_readonly": True} if self.postgres and self.read_only
                                                  else {}))
        with self.translate(), Session(engine, expire_on_commit=False) as session:
            yield session

    @contextmanager
    def write(self) -> Iterator[Session]:
        """The one way to write: a transaction that holds the registry's write lock from its
        first statement to its commit, so that writers run one after another.

        SQLite: ``BEGIN IMMEDIATE`` takes the database's write lock. PostgreSQL: the first
        statement locks the ``counters`` row "cluster" FOR UPDATE, at READ COMMITTED: a
        second writer waits there until the first commits, then (READ COMMITTED takes a new
        snapshot per statement) every later statement of it sees all the first wrote, and
        nothing can change under it before it commits. Every writer (analyze, label, merge,
        forget, import) comes through here, so reading the state after the lock is enough.
        REPEATABLE READ would not do: its snapshot is the lock statement's, taken before
        the wait, and PostgreSQL fails the lock ("could not serialize access") instead.

        Cluster ids come from that same row, not from a SEQUENCE: stage 2 numbers the new
        clusters of a write in order before inserting them, so a registry built by
        concurrent writers is the registry of the same writes run one by one, ids included.
        A sequence hands out ids outside the transaction (a rolled-back write burns them, two
        writers interleave them) and would not be the same on SQLite. ids stay below 2^31
        (``repository.MAX_ID``: PostgreSQL's INTEGER)."""
        from fdi_audit.registry.models import Counter

        if self.read_only:
            raise RuntimeError("Registry(read_only=True).write()")
        engine = self.engine.execution_options(fdi_write=True, **self.isolation("READ COMMITTED"))
        with self.translate(), Session(engine, expire_on_commit=False) as session:
            with session.begin():
                # the write lock on back ends without BEGIN IMMEDIATE (SQLite renders no FOR UPDATE)
                locked = session.execute(select(Counter).where(Counter.name == "cluster").with_for_update())
                if locked.first() is None and self.postgres:  # a row to lock (every revision >= 0002 has it)
                    raise RegistryError(f"registry {self.display} has no cluster counter (its counters table "
                                        f"was changed outside fdi-audit); restore a backup, or pass another "
                                        f"--registry")
                yield session
