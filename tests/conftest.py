"""Shared test setup.

Every test gets its own empty cluster registry (``FDI_AUDIT_REGISTRY`` in a tmp dir), so
that `fdi-audit analyze` in one test never sees clusters learned in another and nothing is
written to ./fdi-registry.sqlite of the checkout."""

import pytest


@pytest.fixture(autouse=True)
def isolated_registry(tmp_path, monkeypatch):
    monkeypatch.setenv("FDI_AUDIT_REGISTRY", str(tmp_path / "fdi-registry.sqlite"))


# --- PostgreSQL ------------------------------------------------------------------------
# One server for the session: FDI_AUDIT_TEST_POSTGRES (a URL of a user who may CREATE
# DATABASE; .ci/run starts one and sets it), else a throwaway one started here (initdb +
# pg_ctl, ~1 s) when PostgreSQL is installed. Each test gets a database of its own.
import itertools
import os
import tempfile
from pathlib import Path

POSTGRES_ENV = "FDI_AUDIT_TEST_POSTGRES"
database_numbers = itertools.count()


@pytest.fixture(scope="session")
def postgres_server():
    """The admin URL of a PostgreSQL server for the whole session (see above)."""
    try:
        import psycopg  # noqa: F401
    except ImportError:
        pytest.skip("psycopg 3 is not installed (pip install '.[postgres]')")
    from postgres_server import binaries, start, stop

    given = os.environ.get(POSTGRES_ENV)
    if given:
        yield given
        return
    if binaries() is None:
        pytest.skip(f"no PostgreSQL installed (initdb, pg_ctl not in PATH nor /usr/lib/postgresql/*/bin) "
                    f"and {POSTGRES_ENV} not set")
    directory = Path(tempfile.mkdtemp(prefix="fdi-audit-pg-"))
    try:
        url = start(directory)
    except Exception:
        stop(directory)
        raise
    try:
        yield url
    finally:
        stop(directory)


@pytest.fixture
def postgres_url(postgres_server):
    """The URL of a new, empty database of its own on the session's server (dropped after)."""
    from postgres_server import admin_connection
    from sqlalchemy.engine import make_url

    name = f"fdi_test_{os.getpid()}_{next(database_numbers)}"
    with admin_connection(postgres_server) as con:
        con.execute(f'CREATE DATABASE "{name}"')
    yield make_url(postgres_server).set(database=name).render_as_string(hide_password=False)
    with admin_connection(postgres_server) as con:
        con.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(params=["sqlite", "postgres"])
def any_registry(request, tmp_path):
    """A registry location on each back end in turn: a new SQLite file, then a new
    PostgreSQL database (``postgres_url``)."""
    if request.param == "sqlite":
        return str(tmp_path / "reg.sqlite")
    return request.getfixturevalue("postgres_url")
