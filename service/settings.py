"""Settings of the service and the CLI, from the environment (prefix ``GEARWATCH_``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal
from urllib.parse import urlsplit

from platformdirs import user_cache_dir, user_data_dir
from dsp.wear import STATE_MIN_PROBABILITY
from pydantic import BaseModel, ConfigDict, Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict


class OidcGrant(BaseModel):
    """A role on a subtree that membership of a provider's group gives."""

    model_config = ConfigDict(extra="forbid")
    role: Literal["read", "write", "admin"]
    path: str = Field(default="", max_length=500)


class Settings(BaseSettings):
    """``GEARWATCH_CACHE_DIR``: where twin curves are cached (default: the user cache directory).
    ``GEARWATCH_DATA_DIR``: the service's data (database file, raw uploads).
    ``GEARWATCH_DATABASE_URL``: any SQLAlchemy URL; default a SQLite file in the data directory.
    ``GEARWATCH_MAX_UPLOAD_BYTES``: the largest upload the API takes (413 beyond).
    ``GEARWATCH_SCHEDULER_TICK_S``: seconds between the scheduler's checks for due reports.
    ``GEARWATCH_ANALYSIS_WORKERS``: processes that analyse uploads (default: the cores, at most 4;
    0 analyses in the request's thread).
    ``GEARWATCH_MAX_SAMPLES``: the samples a record may hold over the channels read (413 beyond).
    ``GEARWATCH_ANALYSIS_MEMORY_BYTES``: the address-space ceiling of each analysis process (0: none).
    ``GEARWATCH_MAX_JSON_BYTES``: the largest JSON (any non-upload) body an ``/api`` route takes (413 beyond).
    ``GEARWATCH_MAX_CURVE_BUILDS``: twin curves built at once (503 with Retry-After beyond).
    ``GEARWATCH_CURVE_BUILD_TIMEOUT_S``: the seconds a twin-curve build may run (then it is stopped
    and fails, remembered); ``GEARWATCH_FEASIBILITY_BUDGET_S``: the seconds a new gearbox's dynamics
    check may take (then the gearbox is refused, 422); ``GEARWATCH_CURVE_BUILD_BOUND_S``: the CPU
    seconds a curve build is allowed by its estimate at creation (a gearbox estimated over it is
    refused, 422, naming the torque range's lower end).
    ``GEARWATCH_HEADER_TIMEOUT_S``, ``GEARWATCH_BODY_TIMEOUT_S``, ``GEARWATCH_MIN_BODY_RATE_BPS``: how
    long ``gearwatch serve`` waits for a request's headers, between two chunks of its body, and the
    body rate it needs after the first 10 s; a connection past them is closed.
    ``GEARWATCH_MAX_UPLOADS_PER_KEY``: uploads one API key may run at once (429 with Retry-After beyond).
    ``GEARWATCH_MAX_HEAVY_PER_KEY``: CPU-heavy requests (synthetic records, twin curves built for a
    read) one API key may run at once (429 with Retry-After beyond); ``GEARWATCH_HEAVY_BUDGET_S``:
    the seconds one may take before it is stopped (422).
    ``GEARWATCH_REPORT_CATCHUP_MAX``: the most recent periods a schedule's catch-up makes (the older
    ones are skipped, counted in the schedule's ``skipped_periods``).
    ``GEARWATCH_ALLOWED_HOSTS``: the ``Host`` names the service answers (a JSON list; 400 for any
    other); default: the address ``gearwatch serve`` binds (``GEARWATCH_BIND_HOST``), localhost,
    127.0.0.1, ::1 and the host of ``GEARWATCH_PUBLIC_URL``.
    ``GEARWATCH_METRICS_TOKEN``: the Bearer token ``/metrics`` needs; unset, only loopback clients get it.

    ``GEARWATCH_SESSION_SECRET``: the key that signs dashboard session cookies and CSRF tokens
    (default: generated once into ``session-secret`` in the data directory, so every process on one
    data directory agrees). ``GEARWATCH_SESSION_TTL_S``: how long a dashboard sign-in lasts.

    ``GEARWATCH_HOUSEKEEPING_GRACE_S``: age (by modification time) past which staging files and
    unreferenced blobs are removed by housekeeping; ``GEARWATCH_HOUSEKEEPING_INTERVAL_S``: how often
    the scheduler runs it.
    ``GEARWATCH_RAW_RETENTION_DAYS``: records older than this (by recording time) lose their raw file
    to housekeeping, their analyses and stored views kept (unset: raw files are kept forever; an
    asset's ``raw_retention_days`` overrides it).
    ``GEARWATCH_ANALYSIS_DOC_RETENTION_DAYS``: analyses older than this (by recording time) lose
    their document in the blob store (the full analysis object and the plotted arrays) to
    housekeeping; their compact rows stay, and pages and reports render from them (unset: kept
    forever; a calibration baseline's document is always kept, the change tests read it).
    ``GEARWATCH_BLOB_URL``: where raw files live: a directory (default ``<data dir>/blobs``) or
    ``s3://bucket/prefix`` (S3-compatible object storage through boto3: endpoint and credentials
    from ``AWS_ENDPOINT_URL``, ``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``, ``AWS_REGION``);
    ``GEARWATCH_BLOB_CHUNK_BYTES``: the part size of multipart uploads to it (S3's minimum is 5 MiB).
    ``GEARWATCH_OUTBOX_TICK_S``: seconds between the scheduler's deliveries of due notifications;
    ``GEARWATCH_OUTBOX_BACKOFF_S``: the wait after a first failed delivery (doubled per attempt);
    ``GEARWATCH_OUTBOX_CLAIM_LEASE_S``: how long a claimed delivery is its drainer's alone.
    ``GEARWATCH_WEAR_TABLE_*``: the grid of the asset's wear-rate table for the prognosis (built
    once per gearbox in the background after its first prognosis request; JSON lists for the factors).

    Alarm notifications (``service.notify.channels``): ``GEARWATCH_SMTP_URL`` (``smtp://user:pass@host:port``
    or ``smtps://``; STARTTLS when the server offers it), ``GEARWATCH_SMTP_FROM`` (the sender address),
    ``GEARWATCH_MQTT_URL`` (``mqtt://user:pass@host:port`` or ``mqtts://``), ``GEARWATCH_PUBLIC_URL``
    (where people reach the dashboard: the e-mails link to the asset page under it). These servers
    are the operator's, so the outbound policy does not apply to them.

    ``GEARWATCH_OUTBOUND_ALLOW``: what webhooks (of subscriptions and report schedules) may reach
    beyond globally routable addresses: comma-separated CIDRs and host names, e.g.
    ``10.20.0.0/16,hooks.plant.internal`` (``service.notify.outbound``); empty, none. Only the
    environment sets it: a target given through the API never widens it.

    ``GEARWATCH_QUEUE_URL``: ``redis://...`` or ``amqp://...`` selects queued mode (uploads are
    analysed by ``gearwatch worker`` processes through Dramatiq); unset, embedded mode.
    ``GEARWATCH_QUEUE_NAMESPACE``: the prefix of the queue's names (Redis keys, RabbitMQ queues), so
    several installations share one broker. ``GEARWATCH_JOB_MAX_RETRIES``: failed attempts after
    which a record is ``failed``; ``GEARWATCH_JOB_BACKOFF_S``: the wait before the first retry
    (doubled per retry). ``GEARWATCH_QUEUE_SWEEP_S``: age of a ``queued`` record past which the
    scheduler puts it on the queue again. ``GEARWATCH_QUEUE_HEARTBEAT_S``: how long a Redis worker
    may be silent before its unacknowledged jobs go to another (RabbitMQ redelivers on the closed
    connection). ``GEARWATCH_WORKER_METRICS_PORT``, ``GEARWATCH_WORKER_METRICS_HOST``: where
    ``gearwatch worker`` serves its metrics (default 127.0.0.1)."""

    model_config = SettingsConfigDict(env_prefix="GEARWATCH_", extra="ignore")

    cache_dir: Path = Field(default_factory=lambda: Path(user_cache_dir("gearwatch")))
    data_dir: Path = Field(default_factory=lambda: Path(user_data_dir("gearwatch")))
    database_url: str | None = None
    max_upload_bytes: int = Field(default=256 * 1024 * 1024, gt=0)
    #: Processes that analyse uploads (0: in the request's worker thread).
    analysis_workers: int = Field(default_factory=lambda: min(4, os.cpu_count() or 1), ge=0)
    #: Samples over the channels read (vibration and tacho), checked from the file's headers before
    #: anything is allocated: 16 M is 5 min at 25.6 kHz with a tacho (10 min without).
    max_samples: int = Field(default=16_000_000, gt=0)
    #: Address space of an analysis process (RLIMIT_AS): a record that gets past the header checks
    #: and still needs more fails its own job with a 413, never the server. 0: no ceiling.
    analysis_memory_bytes: int = Field(default=3 * 1024**3, ge=0)
    #: Seconds between the scheduler's checks for due reports.
    scheduler_tick_s: float = Field(default=30.0, gt=0)
    max_json_bytes: int = Field(default=65536, gt=0)
    max_curve_builds: int = Field(default=2, ge=1)
    #: The most probable wear band's probability below which a record's state is ``uninformative``
    #: (GEARWATCH_STATE_MIN_PROBABILITY; dsp.wear.STATE_MIN_PROBABILITY says where it was chosen).
    state_min_probability: float = Field(default=STATE_MIN_PROBABILITY, gt=0, le=1)
    #: Seconds a twin-curve build may run (in a process of its own); past it the process is ended
    #: and the build fails with that reason, remembered until the asset changes or a rebuild.
    curve_build_timeout_s: float = Field(default=300.0, gt=0)
    #: CPU seconds a twin-curve build is allowed by its estimate at creation
    #: (twin.feasibility.estimate_build): a gearbox estimated over it is refused (422) at once.
    curve_build_bound_s: float = Field(default=60.0, gt=0)
    #: Seconds the dynamics check of a new gearbox (the healthy mesh solved at the operating
    #: range's corners, in a process of its own) may take before the gearbox is refused.
    feasibility_budget_s: float = Field(default=30.0, gt=0)
    header_timeout_s: float = Field(default=10.0, gt=0)
    body_timeout_s: float = Field(default=60.0, gt=0)
    min_body_rate_bps: float = Field(default=10000.0, ge=0)
    max_uploads_per_key: int = Field(default=8, ge=1)
    max_heavy_per_key: int = Field(default=2, ge=1)
    heavy_budget_s: float = Field(default=120.0, gt=0)
    report_catchup_max: int = Field(default=3, ge=1)
    #: None: :meth:`hosts` (the bound address, loopback names and the public URL's host)
    allowed_hosts: list[str] | None = None
    #: the address ``gearwatch serve`` binds (it sets this for its app)
    bind_host: str = "127.0.0.1"
    metrics_token: str | None = Field(default=None, min_length=16)
    #: Signs dashboard session cookies and CSRF tokens; None: the data directory's generated one.
    session_secret: SecretStr | None = Field(default=None, min_length=32)
    #: Seconds a dashboard sign-in lasts (a working day by default).
    session_ttl_s: float = Field(default=8 * 3600.0, gt=0)
    #: Sign-in through an OpenID Connect provider (service/access/oidc.py); None: API keys only.
    oidc_issuer: str | None = Field(default=None, min_length=1)
    oidc_client_id: str | None = Field(default=None, min_length=1)
    oidc_client_secret: SecretStr | None = None
    oidc_scopes: str = "openid profile email"
    #: the ID token's claim that lists the user's groups
    oidc_groups_claim: str = "groups"
    #: JSON: group -> a role on a path, or a list of them: {"plant-a-admins": {"role": "admin", "path": "plant-a/"}}
    oidc_role_map: dict[str, OidcGrant | list[OidcGrant]] = Field(default_factory=dict)
    #: the callback URL registered at the provider; None: ``public_url`` + /auth/oidc/callback
    oidc_redirect_url: str | None = None
    #: Staging files and unreferenced blobs younger than this (seconds, by mtime) are never removed:
    #: longer than any upload waits between its last write and its record's commit.
    housekeeping_grace_s: float = Field(default=3600.0, ge=0)
    housekeeping_interval_s: float = Field(default=3600.0, gt=0)
    raw_retention_days: float | None = Field(default=None, gt=0)
    #: days the audit trail keeps its rows (housekeeping deletes older ones); None: kept forever
    audit_retention_days: float | None = Field(default=None, gt=0)
    analysis_doc_retention_days: float | None = Field(default=None, gt=0)
    blob_url: str | None = Field(default=None, min_length=1)
    blob_chunk_bytes: int = Field(default=8 * 1024 * 1024, ge=5 * 1024 * 1024)
    outbox_tick_s: float = Field(default=5.0, gt=0)
    outbox_backoff_s: float = Field(default=30.0, gt=0)
    #: A claimed message is another drainer's again after this (its drainer died mid-delivery);
    #: longer than any one delivery takes (the senders time out after 10 s).
    outbox_claim_lease_s: float = Field(default=60.0, gt=0)
    smtp_url: SecretStr | None = None
    smtp_from: str = "gearwatch@localhost"
    mqtt_url: SecretStr | None = None
    public_url: str = "http://127.0.0.1:8000"
    #: checked (each entry a CIDR or a host name) when the outbound policy is built from it, at start
    outbound_allow: str = ""
    #: The wear-rate table the prognosis integrates the load history over: grid cells of each simulate_wear run, the
    #: speed and torque factors on the nominal point, and the deepest tabulated depth (um).
    wear_table_profile_cells: int = Field(default=20, ge=4, le=2000)
    wear_table_width_cells: int = Field(default=12, ge=4, le=2000)
    wear_table_speed_factors: list[float] = Field(default_factory=lambda: [0.75, 1.0, 1.25])
    wear_table_torque_factors: list[float] = Field(default_factory=lambda: [0.5, 0.75, 1.0, 1.25, 1.5])
    wear_table_depth_um: float = Field(default=40.0, gt=0)
    #: seconds a wear-rate table's build may take (it is stopped beyond, and built again on the next
    #: prognosis request): about 2 min on a loaded 2-core machine
    wear_table_budget_s: float = Field(default=900.0, gt=0)
    queue_url: str | None = Field(default=None, pattern=r"^(redis|rediss|amqp|amqps)://")
    queue_namespace: str = Field(default="gearwatch", pattern=r"^[A-Za-z0-9_.-]{1,100}$")
    job_max_retries: int = Field(default=3, ge=1)
    job_backoff_s: float = Field(default=5.0, gt=0)
    queue_sweep_s: float = Field(default=300.0, gt=0)
    queue_heartbeat_s: float = Field(default=60.0, gt=0)
    worker_metrics_port: int = Field(default=9191, ge=0, le=65535)
    #: loopback by default: the worker's metrics have no token (a container sets 0.0.0.0 on its
    #: private network, for Prometheus: docker/compose.scaled.yaml)
    worker_metrics_host: str = "127.0.0.1"

    @property
    def hosts(self) -> frozenset[str]:
        """The ``Host`` names answered (lower case, without port)."""
        if self.allowed_hosts is not None:
            return frozenset(h.lower() for h in self.allowed_hosts)
        public = urlsplit(self.public_url).hostname
        return frozenset(h.lower() for h in (self.bind_host, "localhost", "127.0.0.1", "::1", public) if h)

    @property
    def database(self) -> str:
        return self.database_url or f"sqlite:///{self.data_dir / 'gearwatch.db'}"
