"""Shared test setup.

Every test gets its own empty cluster registry (``FDI_AUDIT_REGISTRY`` in a tmp dir), so
that `fdi-audit analyze` in one test never sees clusters learned in another and nothing is
written to ./fdi-registry.sqlite of the checkout."""

import pytest


@pytest.fixture(autouse=True)
def isolated_registry(tmp_path, monkeypatch):
    monkeypatch.setenv("FDI_AUDIT_REGISTRY", str(tmp_path / "fdi-registry.sqlite"))
