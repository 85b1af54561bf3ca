"""Settings of the service and the CLI, from the environment (prefix ``GEARWATCH_``)."""

from __future__ import annotations

import os
from pathlib import Path

from platformdirs import user_cache_dir, user_data_dir
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """``GEARWATCH_CACHE_DIR``: where twin curves are cached (default: the user cache directory).
    ``GEARWATCH_DATA_DIR``: the service's data (database file, raw uploads).
    ``GEARWATCH_DATABASE_URL``: any SQLAlchemy URL; default a SQLite file in the data directory.
    ``GEARWATCH_MAX_UPLOAD_BYTES``: the largest upload the API takes (413 beyond).
    ``GEARWATCH_SCHEDULER_TICK_S``: seconds between the scheduler's checks for due reports.
    ``GEARWATCH_ANALYSIS_WORKERS``: processes that analyse uploads (default: the cores, at most 4;
    0 analyses in the request's thread).
    ``GEARWATCH_HOUSEKEEPING_GRACE_S``: age (by modification time) past which staging files and
    unreferenced blobs are removed by housekeeping; ``GEARWATCH_HOUSEKEEPING_INTERVAL_S``: how often
    the scheduler runs it.
    ``GEARWATCH_OUTBOX_TICK_S``: seconds between the scheduler's deliveries of due notifications;
    ``GEARWATCH_OUTBOX_BACKOFF_S``: the wait after a first failed delivery (doubled per attempt)."""

    model_config = SettingsConfigDict(env_prefix="GEARWATCH_", extra="ignore")

    cache_dir: Path = Field(default_factory=lambda: Path(user_cache_dir("gearwatch")))
    data_dir: Path = Field(default_factory=lambda: Path(user_data_dir("gearwatch")))
    database_url: str | None = None
    max_upload_bytes: int = Field(default=256 * 1024 * 1024, gt=0)
    #: Processes that analyse uploads (0: in the request's worker thread).
    analysis_workers: int = Field(default_factory=lambda: min(4, os.cpu_count() or 1), ge=0)
    #: Seconds between the scheduler's checks for due reports.
    scheduler_tick_s: float = Field(default=30.0, gt=0)
    #: Staging files and unreferenced blobs younger than this (seconds, by mtime) are never removed:
    #: longer than any upload waits between its last write and its record's commit.
    housekeeping_grace_s: float = Field(default=3600.0, ge=0)
    housekeeping_interval_s: float = Field(default=3600.0, gt=0)
    outbox_tick_s: float = Field(default=5.0, gt=0)
    outbox_backoff_s: float = Field(default=30.0, gt=0)

    @property
    def database(self) -> str:
        return self.database_url or f"sqlite:///{self.data_dir / 'gearwatch.db'}"
