"""The security tests use the service tests' fixtures: a fresh database per test, keys of every
scope, a client of the app."""

from tests.service.conftest import asset, client, curve_cache, database_url, keys, settings  # noqa: F401
