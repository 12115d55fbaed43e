"""The store every store test runs against, once on SQLite (the embedded setup) and once on this
machine's PostgreSQL in a schema of its own."""

from __future__ import annotations

import pytest

from models_store import open_store
from tests.support.store_schema import postgres_available, postgres_schema

BACKENDS = ["sqlite", pytest.param("postgres", marks=pytest.mark.services)]


@pytest.fixture(params=BACKENDS)
def store(request, tmp_path):
    if request.param == "sqlite":
        yield open_store(f"sqlite:///{tmp_path / 'store.db'}", install_default=False)
        return
    if not postgres_available():
        pytest.skip("PostgreSQL is not answering on 127.0.0.1:5432")
    with postgres_schema() as url:
        yield open_store(url, install_default=False)
