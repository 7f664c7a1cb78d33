"""Alembic environment of the fdi-audit registry.

fdi-audit runs migrations programmatically and passes its connection in
``config.attributes["connection"]``; with plain ``alembic`` the URL comes from
``sqlalchemy.url`` or the FDI_AUDIT_REGISTRY environment variable."""

from alembic import context

from fdi_audit.registry.models import Base

config = context.config
target_metadata = Base.metadata


def run_migrations_offline() -> None:
    from fdi_audit.registry.db import resolve_location

    url = config.get_main_option("sqlalchemy.url") or resolve_location()[0]
    context.configure(url=url, target_metadata=target_metadata, literal_binds=True,
                      render_as_batch=True, dialect_opts={"paramstyle": "named"})
    with context.begin_transaction():
        context.run_migrations()


def run_with(connection) -> None:
    context.configure(connection=connection, target_metadata=target_metadata, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        run_with(connection)
        return
    from fdi_audit.registry.db import make_engine, resolve_location

    engine = make_engine(config.get_main_option("sqlalchemy.url") or resolve_location()[0])
    with engine.connect() as connection:
        run_with(connection)


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
