"""Fixtures shared by the whole test suite.

PostgreSQL: ``scripts/test-all`` (and so ``.ci/run``) starts a throw-away server with
``scripts/pg-start`` and exports its SQLAlchemy admin URL as ``ITIRE_TEST_PG_URL``
(``postgresql+psycopg://postgres@127.0.0.1:PORT/postgres``). Without it the PostgreSQL tests are
skipped locally but FAIL when ``CI`` is set: CI must never pass by silently skipping them. To run
them by hand::

    export ITIRE_TEST_PG_URL=$(bash scripts/pg-start /tmp/itire-pg)
    pytest -m postgres
    bash scripts/pg-stop /tmp/itire-pg

Fixtures:

- ``pg_url``: the admin URL (session scope).
- ``db_url``: parametrized over ``sqlite`` and ``postgres``: a fresh, empty database per test, as a
  SQLAlchemy URL string: a SQLite file in ``tmp_path`` or a uniquely named PostgreSQL database
  created for the test and dropped after it (``WITH (FORCE)``, so connections left open by the test
  do not block the drop). The postgres case carries the ``postgres`` mark (``-m "not postgres"``).

Hypothesis runs derandomized (the same examples on every run and machine: CI stays
deterministic); ``ITIRE_HYPOTHESIS=explore`` draws fresh random examples for a local hunt.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator

import pytest
from hypothesis import settings

settings.register_profile("deterministic", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile("explore" if os.environ.get("ITIRE_HYPOTHESIS") == "explore" else "deterministic")

PG_URL_ENV = "ITIRE_TEST_PG_URL"


def in_ci() -> bool:
    """True when running under CI (env ``CI`` set to anything but empty/0/false)."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


@pytest.fixture(scope="session")
def pg_url() -> str:
    """SQLAlchemy URL of the test PostgreSQL server's ``postgres`` database (admin rights)."""
    url = os.environ.get(PG_URL_ENV, "").strip()
    if not url:
        message = f"{PG_URL_ENV} is not set (export {PG_URL_ENV}=$(bash scripts/pg-start DIR))"
        if in_ci():
            pytest.fail(f"{message}; CI must run the PostgreSQL tests", pytrace=False)
        pytest.skip(message)
    import sqlalchemy as sa

    engine = sa.create_engine(url)
    try:
        with engine.connect() as conn:
            conn.execute(sa.text("SELECT 1"))
    except sa.exc.OperationalError as exc:
        pytest.fail(f"{PG_URL_ENV}={url} does not connect: {exc.orig}", pytrace=False)
    finally:
        engine.dispose()
    return url


@pytest.fixture(scope="session")
def _pg_admin_engine(pg_url: str):
    import sqlalchemy as sa

    engine = sa.create_engine(pg_url, isolation_level="AUTOCOMMIT", pool_size=1)
    yield engine
    engine.dispose()


@pytest.fixture
def pg_database_url(_pg_admin_engine) -> Iterator[str]:
    """URL of a fresh PostgreSQL database created for this test and dropped after it."""
    import sqlalchemy as sa

    name = f"itire_test_{uuid.uuid4().hex[:16]}"
    with _pg_admin_engine.connect() as conn:
        conn.execute(sa.text(f'CREATE DATABASE "{name}"'))
    url = _pg_admin_engine.url.set(database=name).render_as_string(hide_password=False)
    try:
        yield url
    finally:
        with _pg_admin_engine.connect() as conn:
            conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def db_url(request: pytest.FixtureRequest, tmp_path) -> str:
    """A fresh empty database URL: SQLite file in ``tmp_path``, or a new PostgreSQL database."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'itire.db'}"
    return request.getfixturevalue("pg_database_url")
