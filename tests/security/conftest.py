"""The security tests use the service tests' fixtures (a fresh database, keys, an app client, an
asset of the paper's gearbox)."""

from tests.service.conftest import asset, blob_url, client, database_url, keys, s3_server, sessions, settings  # noqa: F401
