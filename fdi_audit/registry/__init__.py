"""The persistent cluster registry: SQLAlchemy 2 models, programmatic Alembic upgrade and
the repository the application layer uses."""

from fdi_audit.registry.db import Registry, resolve_location
from fdi_audit.registry.models import Base

__all__ = ["Base", "Registry", "resolve_location"]
