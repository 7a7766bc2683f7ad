"""Shared test setup: the OpenMP policy must be set before anything imports torch."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import tempfile

# The verdict cache's machine key (safenet_core.annotation.verdicts) lives outside the session
# folders; the tests keep theirs in a folder of their own rather than the user's ~/.cache.
os.environ.setdefault("SAFENET_CACHE_DIR", tempfile.mkdtemp(prefix="safenet-test-cache-"))

import uuid
from collections.abc import Iterator

import pytest


@pytest.fixture(scope="session")
def pg_server() -> Iterator[object]:
    """A throwaway PostgreSQL server for the whole run (tests/_support/pg_support.py).

    Skips with one line saying why where none can be had (no root, no Debian package); under
    ``CI=true`` that is a failure: CI runs as root and ``scripts/test.sh`` installs the package.
    """
    import pg_support

    why = pg_support.why_not()
    if why is not None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI must run the PostgreSQL tests, but {why}")
        pytest.skip(f"no PostgreSQL server: {why}")
    with pg_support.cluster() as c:
        yield c


@pytest.fixture
def pg_url(pg_server: object) -> Iterator[str]:
    """The URL of a fresh, empty database on :func:`pg_server` (dropped after the test)."""
    import psycopg

    base = pg_server.url  # type: ignore[attr-defined]
    name = f"t_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(base, autocommit=True) as db:
        db.execute(f"CREATE DATABASE {name}")
    head, _, _ = base.rpartition("/")
    yield f"{head}/{name}"
    with psycopg.connect(base, autocommit=True) as db:
        db.execute(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")
