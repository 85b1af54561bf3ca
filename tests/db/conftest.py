"""Fixtures of the database tests: the service tests' database (SQLite, or PostgreSQL with
``GEARWATCH_TEST_DATABASE=postgresql``)."""

from tests.service.conftest import database_url  # noqa: F401 - a fixture
