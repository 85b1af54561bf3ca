"""Tables. Plain values only: specs are stored as the JSON of their gear files, never as objects."""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Any

from sqlalchemy import JSON, event, Boolean, DateTime, Float, ForeignKey, Index, Integer, LargeBinary, String, Text, TypeDecorator, UniqueConstraint, text
from sqlalchemy.orm import DeclarativeBase, Mapped, declared_attr, mapped_column

from db.compact import CompactMeasured, CompactMetrics, CompactProfile
from db.documents import AnalysisDocument, ReportDocument, analysis_document, remember_store, report_document, set_document


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class UTCDateTime(TypeDecorator):
    """A timestamp that is always timezone-aware UTC in Python. SQLite keeps no zone, so values are
    stored there as naive UTC (which also keeps its text comparisons right); a naive value given to
    the database is taken as UTC."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        value = value.replace(tzinfo=timezone.utc) if value.tzinfo is None else value.astimezone(timezone.utc)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=timezone.utc) if value.tzinfo is None else value.astimezone(timezone.utc)


class Base(DeclarativeBase):
    pass


class Asset(Base):
    """A monitored gearbox: its specification (a preset name or a gear-file dict), state thresholds
    and wear limit, tags."""

    __tablename__ = "assets"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True, nullable=False)
    preset: Mapped[str | None] = mapped_column(String(100))
    gearbox: Mapped[dict | None] = mapped_column(JSON)
    stage: Mapped[int | None] = mapped_column(Integer)
    sensor: Mapped[dict] = mapped_column(JSON, default=dict)
    thresholds_um: Mapped[list] = mapped_column(JSON, nullable=False)
    wear_limit_um: Mapped[float] = mapped_column(nullable=False)
    tags: Mapped[list] = mapped_column(JSON, default=list)
    #: ``{"speed_rpm": [lo, hi], "torque_nm": [lo, hi]}`` of the monitored stage's driver; null means
    #: the default, nominal x [0.5, 1.5] (``service.fleet.assets.operating_range_of``).
    operating_range: Mapped[dict | None] = mapped_column(JSON)
    #: Where the asset sits: "site/area/machine" segments ("" is the root); alarm rules attach to
    #: path prefixes (``service.fleet.hierarchy``).
    path: Mapped[str] = mapped_column(String(500), nullable=False, default="", server_default="", index=True)
    #: days after which housekeeping removes the raw files of the asset's records (by recording
    #: time); null: GEARWATCH_RAW_RETENTION_DAYS applies (and unset there too: kept forever)
    raw_retention_days: Mapped[float | None] = mapped_column(Float)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, onupdate=utcnow, nullable=False)


class ApiKey(Base):
    """An API key, stored as the SHA-256 of the key (the key itself is shown once)."""

    __tablename__ = "api_keys"
    __table_args__ = (UniqueConstraint("name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), nullable=False)
    key_hash: Mapped[str] = mapped_column(String(64), unique=True, nullable=False)
    scope: Mapped[str] = mapped_column(String(16), nullable=False)
    #: the subtree the scope holds on ("" the whole tree)
    path: Mapped[str] = mapped_column(String(500), nullable=False, default="", server_default="")
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    note: Mapped[str | None] = mapped_column(Text)


class User(Base):
    """A person signed in through the identity provider, known by its issuer and subject. The
    grants (``[{"path", "role"}]``) are the ones the group claims of the last sign-in mapped to
    (``GEARWATCH_OIDC_ROLE_MAP``): the provider stays the one place where people are managed."""

    __tablename__ = "users"
    __table_args__ = (UniqueConstraint("issuer", "subject"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    issuer: Mapped[str] = mapped_column(String(500), nullable=False)
    subject: Mapped[str] = mapped_column(String(255), nullable=False)
    name: Mapped[str] = mapped_column(String(200), nullable=False)
    grants: Mapped[list] = mapped_column(JSON, nullable=False, default=list)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    signed_in_at: Mapped[datetime | None] = mapped_column(UTCDateTime)


class WebSession(Base):
    """A signed-in dashboard session: the SHA-256 of its random id (the browser's cookie holds the
    id, signed; the API key itself never leaves the server after sign-in), the key it acts for,
    when it ends. Revoking the key marks its sessions revoked, deleting it deletes them; signing out
    deletes the row, and rows past their expiry are purged at the next sign-in. A session is a
    key's (``key_id``) or a user's (``user_id``), never both."""

    __tablename__ = "web_sessions"

    id_hash: Mapped[str] = mapped_column(String(64), primary_key=True)
    key_id: Mapped[int | None] = mapped_column(ForeignKey("api_keys.id", ondelete="CASCADE"), index=True)
    user_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    expires_at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime)


class Record(Base):
    """One uploaded vibration record: its metadata, the SHA-256 of its bytes and where the bytes live
    (a path relative to the data directory's blob store). The same bytes for the same asset are one
    record."""

    __tablename__ = "records"
    __table_args__ = (UniqueConstraint("asset_id", "content_hash"), Index("ix_records_asset_time", "asset_id", "recorded_at"),
                      # housekeeping asks which blobs any record references
                      Index("ix_records_content_hash", "content_hash"),
                      Index("ix_records_status_queued", "status", "queued_at"),
                      # the prognosis: its inputs' key counts them, its update reads them in hours order
                      Index("ix_records_asset_hours", "asset_id", "operating_hours"))

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    asset_id: Mapped[int] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"), nullable=False)
    recorded_at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    operating_hours: Mapped[float | None] = mapped_column(Float)
    speed_rpm: Mapped[float | None] = mapped_column(Float)
    torque_nm: Mapped[float | None] = mapped_column(Float)
    #: how well ``torque_nm`` is known, percent (None: the default, dsp.wear.TORQUE_UNCERTAINTY_PCT)
    torque_uncertainty_pct: Mapped[float | None] = mapped_column(Float)
    content_hash: Mapped[str] = mapped_column(String(64), nullable=False)
    blob: Mapped[str] = mapped_column(String(300), nullable=False)
    filename: Mapped[str] = mapped_column(String(300), nullable=False)
    #: the name as the client sent it, escaped (service.ingest.filenames.escaped_filename); ``filename``
    #: is the sanitised one
    original_filename: Mapped[str | None] = mapped_column(Text)
    size_bytes: Mapped[int] = mapped_column(Integer, nullable=False)
    fs_hz: Mapped[float] = mapped_column(Float, nullable=False)
    samples: Mapped[int] = mapped_column(Integer, nullable=False)
    channels: Mapped[list] = mapped_column(JSON, nullable=False)
    read_options: Mapped[dict] = mapped_column(JSON, nullable=False)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    #: ``queued`` (stored, its analysis a job on the queue), ``analysed`` or ``failed`` (``error``
    #: says why); embedded mode analyses before storing, so its records are always ``analysed``
    status: Mapped[str] = mapped_column(String(16), nullable=False, default="analysed", server_default="analysed")
    error: Mapped[str | None] = mapped_column(Text)
    #: failed analysis jobs of the record so far (``GEARWATCH_JOB_MAX_RETRIES`` of them: ``failed``)
    attempts: Mapped[int] = mapped_column(Integer, nullable=False, default=0, server_default="0")
    #: when the record was last put on the queue (the sweeper re-enqueues it past GEARWATCH_QUEUE_SWEEP_S)
    queued_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    #: the plant's operating point around the record as an agent read it (from the PLC, by OPC UA):
    #: {"speed_rpm": {"value", "node", "at"}, ...}; None when the upload gave none
    context: Mapped[dict | None] = mapped_column(JSON)
    #: when retention removed the raw file (its analysis and stored views stay); null: the raw file
    #: is kept, and housekeeping keeps its blob
    raw_expired_at: Mapped[datetime | None] = mapped_column(UTCDateTime)


class Analysis(Base):
    """The current analysis of a record (one per record; ``gearwatch reanalyze`` replaces it), as a
    compact row: the columns that queries filter, sort and trend on, and as compact binary
    (``db.compact``) what the estimators read back per record: ``metrics`` (the trend metrics),
    ``measured`` (the harmonic amplitudes and standard errors that a recalibration re-estimates
    from) and ``loglik`` (the likelihood profile the tracked estimate and the prognosis read).

    The full analysis (the API's analysis object, the whole measurement, the plotted arrays) is one
    document in the blob store, named by ``doc`` (its SHA-256; ``service.records.documents``), read
    through :attr:`payload`, :attr:`views` and :attr:`full_measured`. ``doc`` is null once the
    document's retention removed it; the row then answers alone (:attr:`payload` is its summary)."""

    __tablename__ = "analyses"
    __table_args__ = (Index("ix_analyses_asset_time", "asset_id", "recorded_at"),
                      # the prognosis's check of its kept record arrays (the joined rows' last write and
                      # id) and its inputs' key (count, last id, last analysed at), from the index alone
                      Index("ix_analyses_asset_record_created", "asset_id", "record_id", "created_at", "id"))

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    record_id: Mapped[int] = mapped_column(ForeignKey("records.id", ondelete="CASCADE"), unique=True, nullable=False)
    asset_id: Mapped[int] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"), nullable=False)
    recorded_at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    state: Mapped[str | None] = mapped_column(String(40))
    wear_depth_um: Mapped[float | None] = mapped_column(Float)
    wear_lo_um: Mapped[float | None] = mapped_column(Float)
    wear_hi_um: Mapped[float | None] = mapped_column(Float)
    #: the probability of the named band and of a depth past the wear limit (null for analyses
    #: made before the estimate carried them): columns, so that fleet views read no payload
    state_probability: Mapped[float | None] = mapped_column(Float)
    p_over_limit: Mapped[float | None] = mapped_column(Float)
    calibrated: Mapped[bool] = mapped_column(Boolean, default=False, nullable=False)
    #: the shaft speed the analysis measured (rpm) and the torque its wear estimate fitted (N m):
    #: the alarm rules' operating point and the prognosis's inputs; null where none was found
    speed_rpm: Mapped[float | None] = mapped_column(Float)
    fitted_torque_nm: Mapped[float | None] = mapped_column(Float)
    #: the change test's p-value against the asset's baselines (null: not tested)
    change_p_value: Mapped[float | None] = mapped_column(Float)
    metrics: Mapped[dict] = mapped_column(CompactMetrics, nullable=False)
    measured: Mapped[dict | None] = mapped_column(CompactMeasured)
    loglik: Mapped[dict | None] = mapped_column(CompactProfile)
    #: the SHA-256 of the analysis document in the blob store; null: removed by its retention
    doc: Mapped[str | None] = mapped_column(String(64))
    code_version: Mapped[str] = mapped_column(String(40), nullable=False)
    curve_hash: Mapped[str | None] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)

    @property
    def payload(self) -> dict[str, Any]:
        """The analysis object of the API: the document's (:func:`analysis_document`)."""
        return analysis_document(self).payload

    @payload.setter
    def payload(self, value: dict[str, Any]) -> None:
        """A new analysis object alone (no measurement, no view data): ``service.records.rows.fill_row``
        sets the whole document; this serves rows planted by hand."""
        set_document(self, AnalysisDocument(value, None, None))

    @property
    def views(self) -> bytes | None:
        """The record's plot data (``service.analysis.views.view_bytes``); None without."""
        return analysis_document(self).views

    @property
    def full_measured(self) -> dict[str, Any] | None:
        """The whole measurement (the change features, a baseline's shaft averages), else the row's."""
        return analysis_document(self).measured or self.measured


event.listen(Analysis, "load", remember_store)


class Baseline(Base):
    """A record marked as a calibration baseline of its asset, at a known wear depth."""

    __tablename__ = "baselines"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    asset_id: Mapped[int] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"), nullable=False)
    record_id: Mapped[int] = mapped_column(ForeignKey("records.id", ondelete="CASCADE"), unique=True, nullable=False)
    depth_um: Mapped[float] = mapped_column(Float, nullable=False)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)


class TwinCurveRow(Base):
    """A cached twin curve, keyed by the hash of every input (recomputed only when an input changes);
    the arrays as an NPZ blob."""

    __tablename__ = "twin_curves"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    key: Mapped[str] = mapped_column(String(64), unique=True, nullable=False)
    arrays: Mapped[bytes] = mapped_column(LargeBinary, nullable=False)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)


class CurveBuild(Base):
    """The build state of one of an asset's twin curves (its key: the hash of the curve's inputs):
    ``building`` (``at`` when it started), ``ready`` or ``failed`` (``reason`` why; a failed build
    is not started again until the asset changes or a rebuild is asked for). ``speed_rpm`` is the
    curve's speed step (null: the asset's nominal speed)."""

    __tablename__ = "curve_builds"

    asset_id: Mapped[int] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"), primary_key=True)
    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    speed_rpm: Mapped[float | None] = mapped_column(Float)
    state: Mapped[str] = mapped_column(String(16), nullable=False)
    reason: Mapped[str | None] = mapped_column(Text)
    at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)


class _Rollup:
    """Columns of a rollup row: count, sum, min and max of a metric and the widest interval."""

    @declared_attr
    def asset_id(cls) -> Mapped[int]:  # noqa: N805 - SQLAlchemy's declared_attr takes the class
        return mapped_column(ForeignKey("assets.id", ondelete="CASCADE"), primary_key=True)

    metric: Mapped[str] = mapped_column(String(40), primary_key=True)
    n: Mapped[int] = mapped_column(Integer, nullable=False)
    total: Mapped[float] = mapped_column(Float, nullable=False)
    vmin: Mapped[float] = mapped_column(Float, nullable=False)
    vmax: Mapped[float] = mapped_column(Float, nullable=False)
    lo: Mapped[float] = mapped_column(Float, nullable=False)
    hi: Mapped[float] = mapped_column(Float, nullable=False)


class MetricRollup(_Rollup, Base):
    """Per asset, metric and hour (hours since the Unix epoch). Hour-bucket trends read these."""

    __tablename__ = "metric_rollups"

    hour: Mapped[int] = mapped_column(Integer, primary_key=True)


class DailyRollup(_Rollup, Base):
    """The same per day (days since the Unix epoch): day and week trends and sparklines read these."""

    __tablename__ = "metric_rollups_daily"

    day: Mapped[int] = mapped_column(Integer, primary_key=True)


class AssetLatest(Base):
    """The newest analysis (by recording time) of each asset, kept on every upload, so fleet views
    read one row per asset instead of grouping every analysis."""

    __tablename__ = "asset_latest"

    asset_id: Mapped[int] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"), primary_key=True)
    analysis_id: Mapped[int] = mapped_column(ForeignKey("analyses.id", ondelete="CASCADE"), nullable=False)
    recorded_at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    #: ``recorded_at`` in hours since the Unix epoch (the rollups' unit), for index range joins
    hour: Mapped[int] = mapped_column(Integer, nullable=False)
    #: the fleet page's sparkline: mean wear depth per step of the days up to ``recorded_at``
    #: (service.fleet.sparklines), kept with every analysis stored; None: not computed (yet)
    wear_spark_um: Mapped[list | None] = mapped_column(JSON)


class ReportSchedule(Base):
    """A report schedule, per asset or (``asset_id`` NULL) for the fleet: a cron expression or an
    interval in seconds; ``anchor`` is where interval periods start."""

    __tablename__ = "report_schedules"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True, nullable=False)
    asset_id: Mapped[int | None] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"))
    cron: Mapped[str | None] = mapped_column(String(100))
    interval_s: Mapped[int | None] = mapped_column(Integer)
    anchor: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    format: Mapped[str] = mapped_column(String(10), nullable=False)
    webhook_url: Mapped[str | None] = mapped_column(String(500))
    enabled: Mapped[bool] = mapped_column(Boolean, default=True, nullable=False)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    #: signs the webhook's body (X-Gearwatch-Signature), as a subscription's secret does; never shown
    secret: Mapped[str | None] = mapped_column(Text)
    #: why the outbound policy refuses ``webhook_url`` (found at the service's start); NULL: it does not
    outbound_refused: Mapped[str | None] = mapped_column(String(300))
    #: due periods the catch-up skipped (older than its GEARWATCH_REPORT_CATCHUP_MAX most recent)
    skipped_periods: Mapped[int] = mapped_column(Integer, default=0, server_default="0", nullable=False)


class Report(Base):
    """A health report over [period_start, period_end). One per schedule and period (the unique
    constraint makes a report idempotent across restarts and racing schedulers)."""

    __tablename__ = "reports"
    __table_args__ = (UniqueConstraint("schedule_id", "period_start"), Index("ix_reports_asset", "asset_id", "id"))

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    schedule_id: Mapped[int | None] = mapped_column(ForeignKey("report_schedules.id", ondelete="SET NULL"))
    asset_id: Mapped[int | None] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"))
    period_start: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    period_end: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    summary: Mapped[dict] = mapped_column(JSON, nullable=False)
    #: the SHA-256 of the rendered body (HTML and PDF, ``db.documents.ReportDocument``) in the blob store
    doc: Mapped[str | None] = mapped_column(String(64))
    #: whether the body has a PDF (a listing says so without reading the body)
    has_pdf: Mapped[bool] = mapped_column(Boolean, default=False, nullable=False)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)

    def _body(self) -> ReportDocument:
        return report_document(self) or ReportDocument("", None)

    @property
    def html(self) -> str:
        """The rendered HTML, read from the body in the blob store."""
        return self._body().html

    @html.setter
    def html(self, value: str) -> None:
        set_document(self, ReportDocument(value, self._body().pdf))

    @property
    def pdf(self) -> bytes | None:
        """The rendered PDF (None: rendered without), read from the body in the blob store."""
        return self._body().pdf

    @pdf.setter
    def pdf(self, value: bytes | None) -> None:
        set_document(self, ReportDocument(self._body().html, value))
        self.has_pdf = bool(value)


event.listen(Report, "load", remember_store)


class OutboxMessage(Base):
    """A notification to deliver, written in the same transaction as what it announces (so a crash
    loses neither): ``channel`` names the sender (``webhook``; later ``email``, ``mqtt``), ``target``
    its address, ``payload`` the JSON sent identically on every attempt. A drainer claims a row
    by moving ``claimed_until`` into the future (one claimant per row), then marks it delivered or
    schedules the next attempt with backoff; ``abandoned_at`` once the attempts are spent."""

    __tablename__ = "outbox"
    __table_args__ = (Index("ix_outbox_pending", "delivered_at", "abandoned_at", "next_attempt_at"),
                      Index("ix_outbox_subscription", "subscription_id", "id"))

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    channel: Mapped[str] = mapped_column(String(40), nullable=False)
    target: Mapped[str] = mapped_column(String(500), nullable=False)
    payload: Mapped[dict] = mapped_column(JSON, nullable=False)
    attempts: Mapped[int] = mapped_column(Integer, default=0, server_default="0", nullable=False)
    next_attempt_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    claimed_until: Mapped[datetime | None] = mapped_column(UTCDateTime)
    last_error: Mapped[str | None] = mapped_column(Text)
    delivered_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    abandoned_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    #: the subscription an alarm notification is for, and the event it announces (plain numbers, no
    #: foreign keys: the delivery log outlives neither and is never rewritten by a delete)
    subscription_id: Mapped[int | None] = mapped_column(Integer)
    event_id: Mapped[int | None] = mapped_column(Integer)
    #: the report schedule a report's webhook is for (its secret signs it); a plain number likewise
    schedule_id: Mapped[int | None] = mapped_column(Integer)


class Subscription(Base):
    """Who hears of alarm events: the events of assets at ``path`` and below, of level ``min_level``
    or higher and of ``kinds`` (null: every kind), sent by ``channel`` (webhook, email, mqtt) to
    ``target`` (a URL, an address, a topic prefix). ``secret`` signs webhooks; it is never shown."""

    __tablename__ = "subscriptions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    path: Mapped[str] = mapped_column(String(500), nullable=False)
    min_level: Mapped[str] = mapped_column(String(10), nullable=False)
    kinds: Mapped[list | None] = mapped_column(JSON)
    channel: Mapped[str] = mapped_column(String(20), nullable=False)
    target: Mapped[str] = mapped_column(String(500), nullable=False)
    secret: Mapped[str | None] = mapped_column(Text)
    created_by: Mapped[str | None] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    #: why the outbound policy refuses a webhook's ``target`` (found at the service's start); NULL: it does not
    outbound_refused: Mapped[str | None] = mapped_column(String(300))


class UploadClaim(Base):
    """An upload of these bytes for this asset being analysed: taken before the analysis, removed
    in the transaction that stores the record (or when the upload is rejected). The primary key
    lets one of several identical simultaneous uploads analyse; the others wait for its record.
    ``claimed_until`` is a lease its holder renews, so a crashed holder's claim is taken over."""

    __tablename__ = "upload_claims"

    asset_id: Mapped[int] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"), primary_key=True)
    content_hash: Mapped[str] = mapped_column(String(64), primary_key=True)
    claimed_until: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)


class CurveClaim(Base):
    """A twin curve being built (queued mode): the primary key lets one worker of any host build a
    curve key while the others wait for its row; ``claimed_until`` is a lease its holder renews, so
    a killed builder's claim is taken over."""

    __tablename__ = "curve_claims"

    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    claimed_until: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)


class AlarmRule(Base):
    """An alarm rule on a path prefix ("" is the root), inherited down the tree; a rule deeper in the
    tree overrides one of the same name above it. ``alert``/``danger`` are numbers or
    "threshold:mild|moderate|severe" (the asset's own thresholds). See ``service.alarms.rules``."""

    __tablename__ = "alarm_rules"
    __table_args__ = (UniqueConstraint("path", "name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(100), nullable=False)
    path: Mapped[str] = mapped_column(String(500), nullable=False, index=True)
    metric: Mapped[str] = mapped_column(String(60), nullable=False)
    comparison: Mapped[str] = mapped_column(String(1), nullable=False)
    alert: Mapped[Any] = mapped_column(JSON)
    danger: Mapped[Any] = mapped_column(JSON)
    deadband: Mapped[float] = mapped_column(Float, nullable=False, default=0.0)
    delay_records: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    delay_hours: Mapped[float] = mapped_column(Float, nullable=False, default=0.0)
    speed_rpm_range: Mapped[list | None] = mapped_column(JSON)
    torque_nm_range: Mapped[list | None] = mapped_column(JSON)
    basis: Mapped[str] = mapped_column(String(10), nullable=False, default="value")
    enabled: Mapped[bool] = mapped_column(Boolean, nullable=False, default=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, onupdate=utcnow, nullable=False)


class ImplicitRuleStart(Base):
    """When an implicit alarm rule (``service.alarms.rules.default_rules``) began to judge records:
    a rule added by an upgrade judges only the records received after it (re-analysed old records
    would otherwise raise alarms for findings that are months old)."""

    __tablename__ = "implicit_rule_starts"

    name: Mapped[str] = mapped_column(String(100), primary_key=True)
    judges_from: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)


class Alarm(Base):
    """One alarm of an asset under a rule (by name), from raised to cleared. At most one alarm per
    asset and rule is open (not cleared): the partial unique index keeps it so under races."""

    __tablename__ = "alarms"
    __table_args__ = (
        Index("uq_alarms_open", "asset_id", "rule", unique=True, sqlite_where=text("state != 'cleared'"),
              postgresql_where=text("state != 'cleared'")),
        Index("ix_alarms_state", "state"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    asset_id: Mapped[int] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"), nullable=False)
    rule: Mapped[str] = mapped_column(String(100), nullable=False)
    rule_path: Mapped[str] = mapped_column(String(500), nullable=False)
    metric: Mapped[str] = mapped_column(String(60), nullable=False)
    level: Mapped[str] = mapped_column(String(10), nullable=False)
    #: active | acknowledged | shelved | cleared (a shelved alarm past ``shelved_until`` reads as
    #: active or acknowledged again: ``service.alarms.store.effective_state``)
    state: Mapped[str] = mapped_column(String(16), nullable=False)
    value: Mapped[float | None] = mapped_column(Float)
    raised_at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    #: the record whose value raised it (the episode's identity when the asset is re-evaluated)
    raised_record_id: Mapped[int | None] = mapped_column(ForeignKey("records.id", ondelete="SET NULL"))
    acknowledged_by: Mapped[str | None] = mapped_column(String(200))
    acknowledged_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    comment: Mapped[str | None] = mapped_column(Text)
    shelved_until: Mapped[datetime | None] = mapped_column(UTCDateTime)
    cleared_at: Mapped[datetime | None] = mapped_column(UTCDateTime)


class AlarmEvent(Base):
    """A transition of an alarm: the alarm's history, written once and never changed (a person's
    acknowledgement or shelving points to its request's row of the audit trail, ``audit_id``). ``key`` is unique
    per alarm ("raised", "escalated", "cleared"; user actions carry their time), so a re-evaluation
    that finds the same transition again adds nothing."""

    __tablename__ = "alarm_events"
    __table_args__ = (UniqueConstraint("alarm_id", "key"), Index("ix_alarm_events_asset", "asset_id", "id"))

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    alarm_id: Mapped[int] = mapped_column(ForeignKey("alarms.id", ondelete="CASCADE"), nullable=False)
    asset_id: Mapped[int] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"), nullable=False)
    kind: Mapped[str] = mapped_column(String(16), nullable=False)
    key: Mapped[str] = mapped_column(String(60), nullable=False)
    at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    by: Mapped[str | None] = mapped_column(String(200))
    cause: Mapped[str | None] = mapped_column(String(40))
    level: Mapped[str | None] = mapped_column(String(10))
    value: Mapped[float | None] = mapped_column(Float)
    #: a plain number, no foreign key: deleting the record must not rewrite the log
    record_id: Mapped[int | None] = mapped_column(Integer)
    comment: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    #: the audit row of the request that made a user's event (acknowledged, shelved): a plain number,
    #: the audit trail's retention must not rewrite the alarm's history
    audit_id: Mapped[int | None] = mapped_column(Integer)


class AlarmState(Base):
    """The evaluation state of a rule on an asset (pending counts, the open episode), so a new record
    advances it by one step instead of replaying the asset's history. ``last_sample`` names the
    sample an asset-level rule last saw (its latest analysis), so a tick without news is no step."""

    __tablename__ = "alarm_states"

    asset_id: Mapped[int] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"), primary_key=True)
    rule: Mapped[str] = mapped_column(String(100), primary_key=True)
    state: Mapped[dict] = mapped_column(JSON, nullable=False)
    last_sample: Mapped[str | None] = mapped_column(String(100))


class Inspection(Base):
    """A direct wear measurement of the asset at a stop (profilometer, replica, borescope), the
    twin's strongest observation (a depth measured, not inferred from the vibration). Changed only by admin keys; every change is kept in
    :class:`InspectionChange`."""

    __tablename__ = "inspections"
    __table_args__ = (Index("ix_inspections_asset", "asset_id", "operating_hours"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    asset_id: Mapped[int] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"), nullable=False)
    inspected_at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    operating_hours: Mapped[float] = mapped_column(Float, nullable=False)
    max_wear_depth_um: Mapped[float] = mapped_column(Float, nullable=False)
    uncertainty_um: Mapped[float] = mapped_column(Float, nullable=False)
    member: Mapped[str] = mapped_column(String(10), nullable=False)
    method: Mapped[str] = mapped_column(String(20), nullable=False)
    note: Mapped[str | None] = mapped_column(Text)
    created_by: Mapped[str] = mapped_column(String(200), nullable=False)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, onupdate=utcnow, nullable=False)


class InspectionChange(Base):
    """One change of an inspection (created, updated, deleted) with the values after it (before it,
    for a deletion) and who made it. ``inspection_id`` is a plain number: deleting the inspection
    must not rewrite its history."""

    __tablename__ = "inspection_changes"
    __table_args__ = (Index("ix_inspection_changes_inspection", "inspection_id", "id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    inspection_id: Mapped[int] = mapped_column(Integer, nullable=False)
    asset_id: Mapped[int] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"), nullable=False)
    action: Mapped[str] = mapped_column(String(10), nullable=False)
    values: Mapped[dict] = mapped_column(JSON, nullable=False)
    by: Mapped[str] = mapped_column(String(200), nullable=False)
    at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    #: the audit row of the request that made the change (a plain number, as ``AlarmEvent.audit_id``)
    audit_id: Mapped[int | None] = mapped_column(Integer)


class PrognosisSummary(Base):
    """The asset's last ``GET .../prognosis`` answer and the hash of the inputs it was
    computed from (service/asset_prognosis.py): a GET with the same inputs answers it without the update."""

    __tablename__ = "prognosis_summaries"

    asset_id: Mapped[int] = mapped_column(ForeignKey("assets.id", ondelete="CASCADE"), primary_key=True)
    inputs_key: Mapped[str] = mapped_column(String(64), nullable=False)
    body: Mapped[dict] = mapped_column(JSON, nullable=False)
    computed_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, onupdate=utcnow, nullable=False)


class Agent(Base):
    """A data-collection agent beside the acquisition (``gearwatch agent``), as its last heartbeat
    told: when it was last heard, how many records it still holds, its version and its sources."""

    __tablename__ = "agents"

    name: Mapped[str] = mapped_column(String(200), primary_key=True)
    last_seen: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    backlog: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    version: Mapped[str] = mapped_column(String(100), nullable=False, default="")
    #: the per-source counts of the heartbeat ([{kind, name, pending, sent, rejected, last_error}])
    sources: Mapped[list] = mapped_column(JSON, nullable=False, default=list)
    #: the API key the heartbeat came with
    key_name: Mapped[str] = mapped_column(String(200), nullable=False, default="")


class AuditEntry(Base):
    """One state-changing request of a user or a key (service/audit/): who (``actor_kind``, ``actor_name``),
    what (``action``, the object it is about and its fields ``before`` and ``after``; ``changes``: the
    other rows the request wrote), when and from where. Written in the transaction of the change.
    ``asset_id`` is a plain number: the trail outlives the asset it names."""

    __tablename__ = "audit_log"
    __table_args__ = (Index("ix_audit_log_at", "at"), Index("ix_audit_log_object", "object_type", "object_id"),
                      Index("ix_audit_log_actor", "actor_name"), Index("ix_audit_log_asset", "asset_id"),
                      Index("ix_audit_log_path", "path"))

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[datetime] = mapped_column(UTCDateTime, nullable=False)
    actor_kind: Mapped[str] = mapped_column(String(10), nullable=False)
    actor_name: Mapped[str] = mapped_column(String(200), nullable=False)
    action: Mapped[str] = mapped_column(String(100), nullable=False)
    object_type: Mapped[str] = mapped_column(String(60), nullable=False)
    object_id: Mapped[str | None] = mapped_column(String(200))
    asset_id: Mapped[int | None] = mapped_column(Integer)
    #: where the object sits in the site/area/machine tree when it changed (its asset's path, a
    #: rule's or subscription's own); null for objects of the whole tree (keys, sessions, fleet reports)
    path: Mapped[str | None] = mapped_column(String(500))
    before: Mapped[dict | None] = mapped_column(JSON)
    after: Mapped[dict | None] = mapped_column(JSON)
    changes: Mapped[list] = mapped_column(JSON, nullable=False, default=list)
    client: Mapped[str | None] = mapped_column(String(100))
    #: the request: "METHOD path"
    request: Mapped[str] = mapped_column(String(600), nullable=False)
