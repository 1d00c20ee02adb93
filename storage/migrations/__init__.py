"""Alembic migrations of the itire schema (run programmatically by :func:`itire.storage.db.upgrade`)."""
