"""Schema migrations (Alembic, batch mode for SQLite), run programmatically: ``upgrade(url)``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config

MIGRATIONS = Path(__file__).with_name("migrations")


def alembic_config(url: str) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.set_main_option("sqlalchemy.url", url)
    return cfg


def upgrade(url: str, revision: str = "head", blobs: Any = None) -> None:
    """Create or migrate the database at ``url`` to ``revision``; ``blobs``: the blob store a
    migration moves data to (``service.ingest.blobs.BlobStore``; None: the settings')."""
    if url.startswith("sqlite:///"):
        Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    cfg = alembic_config(url)
    cfg.attributes["blobs"] = blobs
    command.upgrade(cfg, revision)
