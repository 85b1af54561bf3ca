"""Housekeeping of the blob store: what a crash or a deleted record left behind, and raw files past
their retention.

Retention first: the records older (by recording time) than their asset's ``raw_retention_days``,
or else ``GEARWATCH_RAW_RETENTION_DAYS``, are marked ``raw_expired_at`` (their analyses, stored
views, rollups and reports stay). A blob is *referenced* while a record not expired names it:
records of several assets can share one blob (dedupe is per asset), so the bytes go only when the
last of them expires or is deleted.

It removes only (1) staging files and (2) blobs that no record references (or only expired ones),
and each only once its modification time is older than the grace period
(``GEARWATCH_HOUSEKEEPING_GRACE_S``). That makes it safe while uploads run, also with several API processes (or hosts) on one blob store and one
database, without any lock between them:

- a staging file being written is touched by every write, and one waiting for its analysis is
  younger than the grace period unless that wait is longer than it (an hour by default);
- a blob gets the time of its commit (:meth:`BlobStore.commit` sets it before the rename, and
  refreshes the time of a file that is there already), and its record's transaction follows the
  commit at once, so a blob whose record is still in flight is never old;
- a candidate blob is first *moved aside* (an atomic rename into ``.trash``), then its time and the
  database are checked again: an upload that refreshed the time just before, or a record committed
  meanwhile, puts it back. An upload that finds it gone writes its own copy. A housekeeping run
  killed in between leaves the file in ``.trash``, and the next run puts back what is referenced
  or recent before it removes anything.

In object storage (:class:`S3BlobStore`) there is no rename: a candidate (``LastModified`` older
than the grace period, no record) has its ``LastModified`` read again just before it is deleted, so
an upload that renewed it meanwhile keeps it; what is left is the one round trip between that read
and the delete, where a second upload of the same unreferenced bytes could lose its blob (a
``410`` on its raw download; its analysis is stored). That needs an upload of bytes that no
record has kept for the whole grace period (deleted or expired), arriving in that instant.

Analysis documents (``service.records.documents``, ``analyses/<aa>/<sha256>`` beside the raw
files) have a retention of their own, ``GEARWATCH_ANALYSIS_DOC_RETENTION_DAYS``: an analysis older
than it (by recording time) has its ``doc`` cleared, and its compact row answers alone from then
on; a calibration baseline keeps its document (the change and local-fault tests of every upload
read its measurement). A document no analysis names (expired, replaced by a re-analysis, or
written for a transaction that rolled back) is removed once older than the grace period, its time
read again just before the delete (a document is written just before its row commits, and writing
the same document again renews its time). Report bodies (``reports/<aa>/<sha256>``) have no
retention; one no report names (its report deleted with its asset, or a rolled-back report) is
removed the same way.

Expired upload claims (of a process killed during an analysis) are removed as well, and the audit
trail's rows older than ``GEARWATCH_AUDIT_RETENTION_DAYS`` (unset: kept).
"""

from __future__ import annotations

import logging
import os
import re
import time
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session, sessionmaker

from db.models import Analysis, Asset, Baseline, Record, Report, UploadClaim

from service.audit.store import expire as expire_audit
from service.ingest.blobs import ANALYSES, REPORTS, BlobStore, DirectoryBlobStore, S3BlobStore, StoredBlob

log = logging.getLogger("gearwatch.housekeeping")

TRASH = ".trash"
_DIGEST = re.compile(r"[0-9a-f]{64}")
#: digests per database query (well under SQLite's and PostgreSQL's parameter limits)
BATCH = 500


@dataclass(frozen=True, slots=True)
class Housekept:
    """What one run removed: staging files, unreferenced blobs, their bytes, expired claims, and
    the records whose raw file expired in this run (their blobs counted in ``blobs_removed`` once no
    other record keeps them)."""

    staging_removed: int
    blobs_removed: int
    bytes_freed: int
    claims_removed: int
    raw_expired: int = 0
    audit_expired: int = 0
    #: analyses whose document passed its retention in this run, and documents removed
    docs_expired: int = 0
    documents_removed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _old(path: Path, cutoff: float) -> os.stat_result | None:
    """The file's stat when it is older than ``cutoff`` (a Unix time), else None (also when gone)."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return st if st.st_mtime < cutoff else None


def _referenced(s: Session, digests: Iterable[str]) -> set[str]:
    items = list(digests)
    found: set[str] = set()
    for i in range(0, len(items), BATCH):
        found.update(s.scalars(select(Record.content_hash).where(Record.content_hash.in_(items[i:i + BATCH]),
                                                                 Record.raw_expired_at.is_(None)).distinct()))
    return found


def _blobs(root: Path) -> Iterator[Path]:
    """The committed blobs: ``<root>/<aa>/<sha256>`` (the dot folders are not blobs)."""
    for folder in root.iterdir():
        if folder.name.startswith(".") or not folder.is_dir():
            continue
        for f in folder.iterdir():
            if _DIGEST.fullmatch(f.name) and f.name[:2] == folder.name:
                yield f


def housekeep(blobs: BlobStore, sessions: sessionmaker[Session], grace_s: float, now: float | None = None, *,
              retention_days: float | None = None, audit_retention_days: float | None = None,
              doc_retention_days: float | None = None) -> Housekept:
    """Mark the records past their raw-file retention and the analyses past their document's, then
    remove stale staging files, unreferenced blobs and documents, expired upload claims and audit
    rows past their retention (module docstring)."""
    now = time.time() if now is None else now
    cutoff = now - grace_s
    expired = expire_raw(sessions, retention_days, datetime.fromtimestamp(now, timezone.utc))
    docs_expired = expire_documents(sessions, doc_retention_days, datetime.fromtimestamp(now, timezone.utc))
    # 1. staging files of uploads that never finished (a crash, a killed worker), and local copies
    # of object-store blobs a killed analysis left
    staging = freed = 0
    if blobs.staging.exists():
        for f in blobs.staging.iterdir():
            st = _old(f, cutoff)
            if st is not None and f.is_file():
                freed += _unlink(f, st)
                staging += 1
    # 2. blobs no record references (or only expired records)
    if isinstance(blobs, S3BlobStore):
        removed, size = _sweep_objects(blobs, sessions, cutoff)
    elif isinstance(blobs, DirectoryBlobStore):
        removed, size = _sweep_directory(blobs, sessions, cutoff)
    else:
        raise TypeError(f"housekeeping knows no blob store {blobs!r}")
    documents, doc_bytes = _sweep_documents(blobs, sessions, cutoff)
    audit = expire_audit(sessions, audit_retention_days, datetime.fromtimestamp(now, timezone.utc))
    out = Housekept(staging, removed, freed + size + doc_bytes, _expired_claims(sessions), expired, audit,
                    docs_expired, documents)
    if staging or removed or out.claims_removed or expired or docs_expired or documents or audit:
        log.info("housekeeping: %d raw file(s) expired, %d analysis document(s) expired, %d staging file(s), "
                 "%d unreferenced blob(s), %d unreferenced document(s), %d bytes, %d expired claim(s), "
                 "%d audit row(s) past retention", expired, docs_expired, staging, removed, documents,
                 out.bytes_freed, out.claims_removed, audit)
    return out


def expire_documents(sessions: sessionmaker[Session], retention_days: float | None, now: datetime) -> int:
    """Clear ``doc`` of the analyses recorded more than ``retention_days`` before ``now`` (None:
    kept), except the baselines'; the analyses cleared."""
    if retention_days is None:
        return 0
    with sessions() as s:
        n = s.execute(update(Analysis).where(Analysis.recorded_at < now - timedelta(days=retention_days),
                                             Analysis.doc.is_not(None),
                                             Analysis.record_id.not_in(select(Baseline.record_id)))
                      .values(doc=None).execution_options(synchronize_session=False)).rowcount
        s.commit()
    return int(n or 0)


def _documents(blobs: BlobStore, namespace: str) -> Iterator[StoredBlob]:
    if isinstance(blobs, S3BlobStore):
        yield from blobs.blobs(namespace)
    elif isinstance(blobs, DirectoryBlobStore):
        root = blobs.root / namespace
        for f in _blobs(root) if root.exists() else ():
            st = _old(f, float("inf"))
            if st is not None:
                yield StoredBlob(f.name, st.st_size, st.st_mtime)
    else:
        raise TypeError(f"housekeeping knows no blob store {blobs!r}")


def _document_mtime(blobs: BlobStore, namespace: str, digest: str) -> float | None:
    if isinstance(blobs, S3BlobStore):
        return blobs.mtime(digest, namespace)
    st = _old(blobs.root / blobs.relpath(digest, namespace), float("inf"))
    return None if st is None else st.st_mtime


def _remove_document(blobs: BlobStore, namespace: str, digest: str) -> None:
    if isinstance(blobs, S3BlobStore):
        blobs.remove(digest, namespace)
    else:
        (blobs.root / blobs.relpath(digest, namespace)).unlink(missing_ok=True)


def _sweep_documents(blobs: BlobStore, sessions: sessionmaker[Session], cutoff: float) -> tuple[int, int]:
    """Analysis documents that no analysis names and report bodies that no report names, older than
    ``cutoff``; (removed, bytes freed)."""
    removed = freed = 0
    for namespace, named_by in ((ANALYSES, Analysis.doc), (REPORTS, Report.doc)):
        batch = [b for b in _documents(blobs, namespace) if b.mtime < cutoff]
        for i in range(0, len(batch), BATCH):
            part = batch[i:i + BATCH]
            with sessions() as s:
                named = set(s.scalars(select(named_by).where(named_by.in_([b.digest for b in part]))))
            for b in part:
                if b.digest in named:
                    continue
                mtime = _document_mtime(blobs, namespace, b.digest)
                if mtime is None or mtime >= cutoff:  # gone, or written again just now
                    continue
                _remove_document(blobs, namespace, b.digest)
                removed, freed = removed + 1, freed + b.size
    return removed, freed


def expire_raw(sessions: sessionmaker[Session], retention_days: float | None, now: datetime) -> int:
    """Mark ``raw_expired_at`` on the records past their asset's retention (its own
    ``raw_retention_days``, else ``retention_days``; neither: kept); the records marked. A queued
    record keeps its raw file until it is analysed."""
    marked = 0
    with sessions() as s:
        own = sorted(set(s.scalars(select(Asset.raw_retention_days).where(Asset.raw_retention_days.is_not(None)))))
        groups: list[tuple[float, Any]] = [(d, Asset.raw_retention_days == d) for d in own]
        if retention_days is not None:
            groups.append((retention_days, Asset.raw_retention_days.is_(None)))
        for days, which in groups:
            # one statement per distinct retention, not per asset
            n = s.execute(update(Record).where(Record.asset_id.in_(select(Asset.id).where(which)),
                                               Record.recorded_at < now - timedelta(days=days),
                                               Record.raw_expired_at.is_(None), Record.status != "queued")
                          .values(raw_expired_at=now).execution_options(synchronize_session=False)).rowcount
            marked += int(n or 0)
        s.commit()
    return marked


def _sweep_objects(blobs: S3BlobStore, sessions: sessionmaker[Session], cutoff: float) -> tuple[int, int]:
    """Unreferenced objects older than ``cutoff``: each read again just before its delete
    (module docstring); (removed, bytes freed)."""
    removed = freed = 0
    batch: list[tuple[str, int]] = []

    def settle() -> None:
        nonlocal removed, freed
        with sessions() as s:
            referenced = _referenced(s, (d for d, _ in batch))
        for digest, size in batch:
            if digest in referenced:
                continue
            mtime = blobs.mtime(digest)
            if mtime is None or mtime >= cutoff:  # gone, or an upload renewed it just now
                continue
            blobs.remove(digest)
            removed, freed = removed + 1, freed + size
        batch.clear()

    for blob in blobs.blobs():
        if blob.mtime < cutoff:
            batch.append((blob.digest, blob.size))
            if len(batch) >= BATCH:
                settle()
    if batch:
        settle()
    return removed, freed


def _sweep_directory(blobs: DirectoryBlobStore, sessions: sessionmaker[Session], cutoff: float) -> tuple[int, int]:
    """Unreferenced files older than ``cutoff``: moved aside, checked again, removed (module
    docstring); (removed, bytes freed)."""
    if not blobs.root.exists():
        return 0, 0
    trash = blobs.root / TRASH
    trash.mkdir(exist_ok=True)
    # a previous run killed after moving files aside: put back what is referenced or recent
    removed, freed = _settle(blobs, sessions, {f.name: f for f in trash.iterdir() if _DIGEST.fullmatch(f.name)},
                             cutoff)
    old = {f.name: f for f in _blobs(blobs.root) if _old(f, cutoff) is not None}
    if old:
        with sessions() as s:
            unreferenced = sorted(set(old) - _referenced(s, old))
        moved: dict[str, Path] = {}
        for name in unreferenced:
            aside = trash / name
            try:
                os.rename(old[name], aside)
            except FileNotFoundError:  # another housekeeper took it
                continue
            if _old(aside, cutoff) is None:  # an upload of the same bytes refreshed it just now
                _restore(blobs, aside)
            else:
                moved[name] = aside
        n, size = _settle(blobs, sessions, moved, cutoff)
        removed, freed = removed + n, freed + size
    return removed, freed


def _settle(blobs: DirectoryBlobStore, sessions: sessionmaker[Session], aside: dict[str, Path], cutoff: float) -> tuple[int, int]:
    """Blobs moved aside (digest -> path): put back those a record references or an upload
    refreshed, remove the others; (removed, bytes freed)."""
    if not aside:
        return 0, 0
    with sessions() as s:
        referenced = _referenced(s, aside)
    removed = freed = 0
    for name, path in aside.items():
        st = _old(path, cutoff)
        if name in referenced or st is None:
            _restore(blobs, path)
        else:
            freed += _unlink(path, st)
            removed += 1
    return removed, freed


def _restore(blobs: DirectoryBlobStore, aside: Path) -> None:
    final = blobs.root / blobs.relpath(aside.name)
    final.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.replace(aside, final)  # if an upload wrote the same bytes there meanwhile, they are equal
    except FileNotFoundError:
        pass


def _unlink(path: Path, st: os.stat_result) -> int:
    try:
        path.unlink()
    except FileNotFoundError:
        return 0
    return st.st_size


def _expired_claims(sessions: sessionmaker[Session]) -> int:
    with sessions() as s:
        n = s.execute(delete(UploadClaim).where(UploadClaim.claimed_until < datetime.now(timezone.utc))).rowcount
        s.commit()
    return int(n or 0)
